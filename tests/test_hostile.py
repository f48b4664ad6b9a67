"""Issue 22's hostile cases: the report, docs, plots, tune and sweep surfaces given what a new user might give
them. Each case ends in a clear one-line message (no traceback), touches nothing it does not own, and loses no
data; a damaged run directory among good ones is skipped and named, the others are reported."""

import json
import shutil
import sys
from pathlib import Path

import pytest
from test_train_cli import small_config

from uavbs_marl import docs, rundir, sweep, train

ROOT = Path(__file__).parent.parent
EPISODES = 64


def one_line_error(text: str) -> None:
    assert "Traceback" not in text, text
    lines = [ln for ln in text.splitlines() if ln.startswith("error: ")]
    assert lines, text


# ------------------------------------------------------------------ 1. files written where they do not belong


@pytest.fixture
def pages(tmp_path, monkeypatch):
    """docs.main writing copies of the pages in tmp_path (and no pictures of the code)."""
    root = tmp_path / "repo"
    (root / "docs").mkdir(parents=True)
    pages = {}
    for name, page in docs.PAGES.items():
        copy = root / page.relative_to(ROOT)
        if not copy.exists():
            shutil.copy(page, copy)
        pages[name] = copy
    monkeypatch.setattr(docs, "ROOT", root)
    monkeypatch.setattr(docs, "PAGES", pages)
    monkeypatch.setattr(docs, "paper_map", lambda: None)
    monkeypatch.setattr(docs, "street_map", lambda: None)
    return pages


@pytest.mark.parametrize("flag", ["--sweep", "--ecosystem", "--paper", "--goal", "--tune", "--scale"])
def test_docs_refuses_an_empty_source_and_writes_no_page(pages, tmp_path, capsys, flag):
    before = {p: p.read_bytes() for p in set(pages.values())}
    empty = tmp_path / "empty"
    empty.mkdir()
    for source in ("/nonexistent", str(empty)):
        assert docs.main([flag, source]) == 2
        err = capsys.readouterr().err
        one_line_error(err)
        assert flag in err and source in err
        assert {p: p.read_bytes() for p in before} == before


def test_train_leaves_a_users_lock_file_alone(tmp_path, capsys):
    d = tmp_path / "d"
    d.mkdir()
    (d / ".lock").write_text("notes\n")
    assert train.main(["--config", str(small_config(tmp_path)), "--out", str(d), "--quiet"]) == 2
    err = capsys.readouterr().err
    one_line_error(err)
    assert str(d) in err and "not a uavbs-marl run directory" in err
    assert (d / ".lock").read_text() == "notes\n" and sorted(p.name for p in d.iterdir()) == [".lock"]
    with pytest.raises(rundir.RunDirError, match="did not write"):  # nor does any other writer take it over
        rundir.RunLock(d, "--out")
    assert (d / ".lock").read_text() == "notes\n"


def test_a_lock_file_left_by_a_killed_trainer_is_still_ours(tmp_path):
    for content in ("", "12345\n"):
        d = tmp_path / f"d{len(content)}"
        d.mkdir()
        (d / ".lock").write_text(content)
        with rundir.create(str(d), force=False) as rd:
            assert rundir.is_marked(rd.path)


@pytest.mark.parametrize("name", ["../escape", "/tmp/escape", "a/b", "..", ".hidden", "x y"])
def test_sweep_refuses_a_config_name_that_is_a_path(tmp_path, capsys, name):
    cfgs = tmp_path / "cfgs"
    cfgs.mkdir()
    shutil.copy(ROOT / "configs" / "paper_n1.toml", tmp_path / "escape.toml")
    out = tmp_path / "cfgs" / "out"
    assert sweep.main(["--config-dir", str(cfgs), "--configs", name, "--out", str(out), "--quick"]) == 2
    err = capsys.readouterr().err
    one_line_error(err)
    assert "--configs" in err and "not a path" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cfgs", "escape.toml"] and not out.exists()


def test_a_plan_naming_a_config_by_a_path_is_refused(tmp_path):
    text = (ROOT / "configs" / "sweep.toml").read_text()
    plan = tmp_path / "plan.toml"
    for key in ("configs", "quick_configs"):
        start = text.index(f"\n{key} = [") + len(f"\n{key} = [")
        plan.write_text(text[:start] + '"../escape", ' + text[start:])
        with pytest.raises(sweep.ConfigError, match=rf"sweep\.{key}\[0\].*not a path"):
            sweep.load_plan(plan)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__]))
