"""Issue 22's hostile cases: the report, docs, plots, tune and sweep surfaces given what a new user might give
them. Each case ends in a clear one-line message (no traceback), touches nothing it does not own, and loses no
data; a damaged run directory among good ones is skipped and named, the others are reported."""

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import fake_run, small_config

from uavbs_marl import docs, executor, plans, rundir, sweep, train
from uavbs_marl.validation import ConfigError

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
        copy.parent.mkdir(parents=True, exist_ok=True)  # docs/studies/ too
        if not copy.exists():
            shutil.copy(page, copy)
        pages[name] = copy
    monkeypatch.setattr(docs, "ROOT", root)
    monkeypatch.setattr(docs, "PAGES", pages)
    monkeypatch.setattr(docs, "paper_map", lambda: None)
    monkeypatch.setattr(docs, "street_map", lambda: None)
    return pages


@pytest.mark.parametrize("flag", ["--sweep", "--ecosystem", "--paper", "--goal", "--goal-ppo", "--tune", "--scale"])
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
        with pytest.raises(ConfigError, match=rf"sweep\.{key}\[0\].*not a path"):
            plans.load_plan(plan)


# ------------------------------------------------------------------ 2. tune says it finished when it did not


def tune_main(tmp_path, *args):
    from uavbs_marl import tune

    return tune.main(["--config", str(ROOT / "configs" / "paper_n2.toml"), *map(str, args)])


@pytest.mark.parametrize("text, field, why", [
    ("[dqn.hidden]\nuniform = [8.0, 64.0]\n", "space.dqn.hidden.uniform", "integer"),
    ("[dqn.batch_size]\nloguniform = [16, 256]\n", "space.dqn.batch_size.loguniform", "integer"),
    ("[train.seed]\nchoice = [0, 1]\n", "space.train.seed", "--seeds"),
    ("[train.agent]\nchoice = [\"dqn\", \"tabular\"]\n", "space.train.agent", "--agent"),
    ("[tabular.alpha]\nuniform = [0.1, 0.5]\n", "space.tabular", "[dqn]"),
])
def test_a_search_space_that_cannot_work_or_lies_is_refused_at_load(tmp_path, capsys, text, field, why):
    space = tmp_path / "space.toml"
    space.write_text(text)
    assert tune_main(tmp_path, "--agent", "dqn", "--space", space, "--out", tmp_path / "out") == 2
    err = capsys.readouterr().err
    one_line_error(err)
    assert field in err and why in err
    assert not (tmp_path / "out").exists()


def test_a_float_search_over_a_float_setting_and_a_choice_over_an_integer_one_load(tmp_path):
    from uavbs_marl import tune
    from uavbs_marl.config import load_config

    space = tmp_path / "space.toml"
    space.write_text("[dqn.lr_start]\nloguniform = [1e-4, 1e-3]\n[dqn.hidden]\nchoice = [8, 16]\n")
    base = load_config(ROOT / "configs" / "paper_n2.toml").to_dict()
    assert tune.load_space(space, base, "dqn") == {"dqn.lr_start": ("loguniform", [1e-4, 1e-3]),
                                                   "dqn.hidden": ("choice", [8, 16])}


def finished_looking_search(out: Path, study: dict | None) -> None:
    """A tune folder with best.toml and trials.csv, as an interrupted search of an older version left them."""
    out.mkdir()
    shutil.copy(ROOT / "configs" / "paper_n2.toml", out / "best.toml")
    (out / "trials.csv").write_text("trial,dqn.lr_start,episodes,score,score_min,early_stopped,run_dirs\n"
                                    "t1,0.001,300,0.5,0.4,True,x\n")
    if study is not None:
        (out / "study.json").write_text(json.dumps(study))


@pytest.mark.parametrize("study, words", [
    ({"search": "interrupted", "interrupted": "SIGINT", "trials_reported": 1}, "interrupted (SIGINT)"),
    ({"search": "running"}, "did not finish"),
    ({"search": "failed"}, "failed"),
    (None, None),  # torn: written below
])
def test_check_only_refuses_a_search_that_did_not_finish(tmp_path, capsys, study, words):
    space = tmp_path / "space.toml"
    space.write_text("[dqn.lr_start]\nloguniform = [1e-4, 1e-3]\n")
    out = tmp_path / "out"
    finished_looking_search(out, study)
    if study is None:
        (out / "study.json").write_text('{"search": "fini')
        words = "cannot be read"
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert tune_main(tmp_path, "--space", space, "--out", out, "--check-only") == 2
    err = capsys.readouterr().err
    one_line_error(err)
    assert words in err and "--check-only" not in err.split("with: ", 1)[1] and "python -m uavbs_marl.tune" in err
    assert "Restart" in err or "restart" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing written, no check run


@pytest.mark.parametrize("make, words", [
    (lambda p: p.write_text("a file"), "is a file"),
    (lambda p: None, None),
])
def test_tune_out_that_cannot_be_a_folder_is_one_line(tmp_path, capsys, make, words):
    space = tmp_path / "space.toml"
    space.write_text("[dqn.lr_start]\nloguniform = [1e-4, 1e-3]\n")
    out = tmp_path / "out"
    make(out)
    if words is None:  # a folder under a file
        out.write_text("x")
        out = out / "sub"
        words = "cannot be made a folder"
    assert tune_main(tmp_path, "--space", space, "--out", out, "--fresh-seeds", "0") == 2
    err = capsys.readouterr().err
    one_line_error(err)
    assert words in err and str(out.name) in err


# ------------------------------------------------------------------ 4. tracebacks instead of one-line errors


@pytest.fixture
def closed_port():
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    return f"127.0.0.1:{port}"


@pytest.fixture
def mute_port():
    """A port where something listens and accepts, but never answers (not a Ray head)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    held = []
    stop = threading.Event()

    def accept():
        srv.settimeout(0.2)
        while not stop.is_set():
            with contextlib.suppress(OSError):
                held.append(srv.accept()[0])

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    yield f"127.0.0.1:{srv.getsockname()[1]}"
    stop.set()
    t.join()
    for c in held:
        c.close()
    srv.close()


ADDRESSES = ["garbage", "", ":", "host:", "host:0", "host:99999", "a b:6379", "http://h:80/x", "nohost.invalid:6379"]


@pytest.mark.parametrize("which", ADDRESSES + ["closed", "mute"])
@pytest.mark.parametrize("cli", ["sweep", "tune"])
def test_a_bad_ray_address_is_one_line_quickly(tmp_path, capsys, closed_port, mute_port, which, cli):
    from uavbs_marl import distributed

    address = {"closed": closed_port, "mute": mute_port}.get(which, which)
    out = tmp_path / "out"
    t0 = time.monotonic()
    if cli == "sweep":
        code = sweep.main(["--quick", "--backend", "ray", "--address", address, "--out", str(out)])
    else:
        space = tmp_path / "space.toml"
        space.write_text("[dqn.lr_start]\nloguniform = [1e-4, 1e-3]\n")
        code = tune_main(tmp_path, "--space", space, "--address", address, "--out", out)
    took = time.monotonic() - t0
    assert code == 2
    err = capsys.readouterr().err
    one_line_error(err)
    assert "--address" in err and repr(address) in err
    assert took < distributed.CONNECT_S + 10  # one bounded connect attempt, nothing like Ray's minutes
    assert not out.exists()


def test_the_report_refuses_a_torn_or_foreign_summary_naming_it_rather_than_table_fewer_runs(tmp_path, capsys):
    from uavbs_marl import report

    fake_run(tmp_path / "runs" / "good")
    for name, text in (("torn", '{"reference": {"optimal_mean'), ("notjson", "not json at all"), ("list", "[1, 2]")):
        d = fake_run(tmp_path / "runs" / name, seed=1)
        (d / "summary.json").write_text(text)
        assert report.main([str(tmp_path / "runs")]) == 2
        captured = capsys.readouterr()
        one_line_error(captured.err)
        assert str(d / "summary.json") in captured.err and "skipped" not in captured.err and not captured.out
        (d / "summary.json").unlink()
        d.rename(tmp_path / f"aside_{name}")
    assert report.main([str(tmp_path / "runs")]) == 0
    assert "| small | 1 | tabular | - |" in capsys.readouterr().out


@pytest.mark.parametrize("var, value", [("UAVBS_MEMORY_LIMIT_GB", "abc"), ("UAVBS_SETUP_LIMIT_S", "-1"),
                                        ("UAVBS_MEMORY_LIMIT_GB", "nan")])
def test_the_reports_environment_variables_are_checked_with_one_line(tmp_path, capsys, monkeypatch, var, value):
    from uavbs_marl import report

    fake_run(tmp_path / "runs" / "good")
    monkeypatch.setenv(var, value)
    assert report.main([str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err
    one_line_error(err)
    assert var in err and len(err.strip().splitlines()) == 1


def test_report_and_plots_name_a_missing_folder_and_an_unwritable_out(tmp_path, capsys):
    from uavbs_marl import plots, report

    assert report.main([str(tmp_path / "nowhere")]) == 2
    one_line_error(capsys.readouterr().err)
    fake_run(tmp_path / "runs" / "good")
    (tmp_path / "file").write_text("x")
    assert report.main([str(tmp_path / "runs"), "--out", str(tmp_path / "file" / "r.md")]) == 1
    one_line_error(capsys.readouterr().err)
    assert plots.main([str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    one_line_error(err)
    assert str(tmp_path / "nowhere") in err


def test_plots_draws_the_good_runs_and_names_the_damaged_one(tmp_path, capsys):
    from uavbs_marl import plots

    good = fake_run(tmp_path / "good")
    bad = fake_run(tmp_path / "bad")
    (bad / "metrics.csv").write_text("learner,episode,mean_sum_rate\ntabular,0,0.5\ntabular,1")
    assert plots.main([str(bad), str(good)]) == 2
    captured = capsys.readouterr()
    one_line_error(captured.err)
    assert f"error: {bad}:" in captured.err and str(good / "fig2_trajectory.png") in captured.out
    assert not (bad / "fig2_trajectory.png").exists()


def test_a_bad_mplbackend_does_not_stop_the_figures(tmp_path):
    d = fake_run(tmp_path / "good")
    env = dict(os.environ, MPLBACKEND="junk", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "uavbs_marl.plots", str(d)], capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert (d / "fig2_trajectory.png").stat().st_size > 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_during_the_trainers_setup_is_one_line_within_seconds(tmp_path, sig):
    """Moving users on 30 x 30 with a slow walk: minutes of per-position maps before the first episode. A stop
    once the run directory is written (the trainer says so) ends it with one line and a run that --resume takes."""
    rng = __import__("random").Random(0)
    users = [[round(rng.uniform(1, 29), 2), round(rng.uniform(1, 29), 2)] for _ in range(4)]
    routes = [[[round(rng.uniform(1, 29), 2), round(rng.uniform(1, 29), 2)]] for _ in range(4)]
    cfg = tmp_path / "slow.toml"
    cfg.write_text(f"[scenario]\nname = \"slow\"\nwidth = 30\nheight = 30\nflight_time = 2000\nusers = {users}\n"
                   f"routes = {routes}\nuser_speed = 0.01\nroute_end = \"bounce\"\nobstacles = []\n"
                   "landing = [[0, 0]]\n")
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "uavbs_marl.train", "--config", str(cfg), "--out", str(out),
                             "--episodes", "10"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        for line in proc.stdout:  # progress, not the clock: the run directory is written, the setup under way
            if line.startswith("run directory:"):
                break
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)  # generous: the point is seconds, not the setup's minutes
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and stderr.strip().splitlines()[-1].startswith(
        f"{signal.Signals(sig).name}: stopped during the setup"), stderr
    assert f"--resume {out}" in stderr
    assert rundir.is_marked(out) and (out / "config.toml").is_file() and not (out / "summary.json").exists()


def test_a_torn_line_of_the_sweeps_log_is_skipped(tmp_path):
    entry = {"argv": [], "mode": "default", "workers": 2, "runs": 4, "ran": 4, "skipped": 0, "failed": 0,
             "wall_s": 60.0, "machine": {"cpu": "c", "cores": 2, "date": "d"}}
    executor.record_timing(tmp_path, entry)
    with (tmp_path / "_sweeps.jsonl").open("a") as fh:
        fh.write('{"argv": [], "mode": "def')  # a sweep killed while appending its line
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "_sweeps.jsonl").write_bytes(b"\xff\xfe[1, 2]\n" + json.dumps(entry).encode() + b"\n")
    assert executor.timings(tmp_path) == [entry] and executor.timings(tmp_path / "other") == [entry]
    assert "| `python -m uavbs_marl.sweep` | 4 | 4 |" in docs.sweep_timing(tmp_path)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__]))
