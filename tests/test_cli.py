"""`uavbs`, the one command: its table of subcommands, each the program `python -m uavbs_marl.NAME` runs, with the
same help whichever way it starts; docs/cli.md is made from the same table and parsers."""

import contextlib
import io
import os
import runpy
import subprocess
import sys
from pathlib import Path
from unittest import mock

import pytest

from uavbs_marl import cli

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "uavbs_marl"
# the console scripts of the venv running the tests (`make setup` installs the project editable into it)
BIN = Path(sys.executable).parent
ENV = {**os.environ, "COLUMNS": "100"}  # argparse wraps to the terminal's width


def run(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(list(argv), capture_output=True, text=True, env=ENV, cwd=ROOT)


def help_in_process(call, argv0: str) -> str:
    """What `--help` prints, run in this process: `call()` with sys.argv = [argv0, "--help"]."""
    out = io.StringIO()
    old = sys.argv
    sys.argv = [argv0, "--help"]
    try:
        with cli.help_width(100), contextlib.redirect_stdout(out), pytest.raises(SystemExit) as stop:
            call()
    finally:
        sys.argv = old
    assert stop.value.code in (0, None)
    return out.getvalue()


# runpy warns that uavbs_marl.plots, a module of the package's imports, is run again as __main__: what python -m does
@pytest.mark.filterwarnings("ignore:'uavbs_marl.plots' found in sys.modules:RuntimeWarning")
@pytest.mark.parametrize("name", list(cli.SUBCOMMANDS))
def test_uavbs_name_and_python_m_give_the_same_help(name):
    via_uavbs = help_in_process(lambda: cli.main([name, "--help"]), "uavbs")
    # python -m starts with the alias unimported; an earlier test's import of it (the alias is the cli module itself)
    # would make runpy refuse the module's loader
    with mock.patch.dict(sys.modules):
        sys.modules.pop(f"uavbs_marl.{name}", None)
        via_module = help_in_process(lambda: runpy.run_module(f"uavbs_marl.{name}", run_name="__main__"),
                                     str(PACKAGE / f"{name}.py"))
    assert via_uavbs == via_module
    assert via_uavbs.startswith(f"usage: uavbs {name} ")
    assert via_uavbs.count("usage:") == 1 and "options:" in via_uavbs


def test_the_console_scripts_and_python_m_print_one_help():
    uavbs = run(str(BIN / "uavbs"), "train", "--help")
    assert uavbs.returncode == 0, uavbs.stderr
    assert uavbs.stdout.startswith("usage: uavbs train ")
    for argv in ([sys.executable, "-m", "uavbs_marl.train", "--help"], [str(BIN / "uavbs-train"), "--help"]):
        proc = run(*argv)
        assert (proc.returncode, proc.stdout) == (0, uavbs.stdout), argv
    evaluate = run(str(BIN / "uavbs-evaluate"), "--help")
    assert evaluate.returncode == 0 and evaluate.stdout == run(str(BIN / "uavbs"), "evaluate", "--help").stdout


def test_uavbs_help_lists_every_subcommand_on_one_line():
    proc = run(str(BIN / "uavbs"), "--help")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    for name, what in cli.SUBCOMMANDS.items():
        assert sum(line.split()[:1] == [name] and line.rstrip().endswith(what) for line in lines) == 1, name
    assert proc.stdout == cli.usage()
    assert run(str(BIN / "uavbs")).stdout == proc.stdout  # no subcommand: the same list


def test_an_unknown_subcommand_is_one_line_and_exit_2(capsys):
    proc = run(str(BIN / "uavbs"), "trian", "--episodes", "3")
    assert proc.returncode == 2 and proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1 and "'trian'" in proc.stderr and "train" in proc.stderr
    assert cli.main(["--config"]) == 2  # an option where the subcommand belongs
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "'--config'" in err


def test_every_program_is_in_the_table_with_a_parser_named_uavbs_name():
    """A subcommand is one line in SUBCOMMANDS, over its module cli/NAME.py (parser(), main()) and its python -m path
    uavbs_marl/NAME.py; and every program of cli/ is in the table (docs.py rewrites this repository's pages, which
    is no user's command)."""
    programs = {p.stem for p in (PACKAGE / "cli").glob("*.py")} - {"__init__", "docs", "stops"}  # stops: a helper
    assert programs == set(cli.SUBCOMMANDS)
    for name in cli.SUBCOMMANDS:
        assert (PACKAGE / f"{name}.py").exists(), f"python -m uavbs_marl.{name}: add its alias uavbs_marl/{name}.py"
        assert cli.parser(name).prog == f"uavbs {name}"
        assert callable(cli.program(name).main)


def test_the_reference_page_is_the_table_and_each_parsers_help():
    text = cli.reference_markdown(columns=100)
    blocks = text.split("```text\n")[1:]
    assert [b.splitlines()[0] for b in blocks] == ["$ uavbs --help"] + [f"$ uavbs {n} --help" for n in cli.SUBCOMMANDS]
    assert cli.usage().strip() in blocks[0]
    with cli.help_width(100):
        train_help = cli.parser("train").format_help()
    assert "--resume DIR" in blocks[1] and train_help.splitlines()[0] in blocks[1]


def test_the_help_width_is_given_back(monkeypatch):
    monkeypatch.setenv("COLUMNS", "37")
    with cli.help_width(100):
        assert os.environ["COLUMNS"] == "100"
    assert os.environ["COLUMNS"] == "37"
    monkeypatch.delenv("COLUMNS")
    with cli.help_width(100):
        pass
    assert "COLUMNS" not in os.environ
