"""A Ray Tune search stopped by SIGTERM (`python -m uavbs_marl.tune`): recorded as interrupted, no best setting and
no check, and --check-only refuses it. Its own file, apart from test_ray_tune.py, so that pytest-xdist's loadfile
runs it beside that file's long search instead of after it."""

import json
import shutil
import signal
import subprocess
import sys
import time

import pytest
from helpers import COMMAND_TIMEOUT, ROOT, TINY, run_command

ray = pytest.importorskip("ray", reason="Ray is not installed: pip install -e '.[ray]' (CI installs it)")

TIMEOUT = COMMAND_TIMEOUT
run = run_command


@pytest.mark.slow(seconds=40)
def test_a_tune_search_stopped_by_sigterm_is_recorded_as_interrupted_and_feeds_nothing(tmp_path):
    """The fault: SIGTERM to the tune driver once it has a trial's first report (waited on by its file, not by
    the clock). The driver asks Tune to stop, exits with one line, records the search as interrupted, writes no
    best setting and runs no check; --check-only then refuses it and says how to restart."""
    cfg = tmp_path / "tiny_long.toml"
    cfg.write_text(TINY + "[dqn]\nepisodes = 1000000\n")  # never finishes by itself
    space = tmp_path / "space.toml"
    space.write_text("[dqn.lr_start]\nloguniform = [1e-4, 3e-3]\n")
    out = tmp_path / "tune"
    cmd = [sys.executable, "-m", "uavbs_marl.tune", "--config", cfg, "--agent", "dqn", "--space", space,
           "--samples", 3, "--seeds", 1, "--chunk", 64, "--workers", 1, "--out", out, "--fresh-seeds", 1]
    proc = subprocess.Popen(list(map(str, cmd)), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + TIMEOUT  # a generous bound on the wait, not a timing being tested
        # the event: Tune's driver has logged a trial's first report (its result.json, written by the driver's
        # logger once the result has reached it). The trial's own summary.json comes before its report, and a
        # SIGTERM between the two (a busy machine) leaves the driver with no reported score
        while not any(p.stat().st_size for p in (out / "ray").rglob("result.json")):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + signal.SIGTERM, stdout + stderr
    assert "Traceback" not in stderr and "Aborted" not in stderr, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("SIGTERM: the search stopped") and "interrupted" in last and "Restart" in last, stderr
    study = json.loads((out / "study.json").read_text())
    assert study["search"] == "interrupted" and study["interrupted"] == "SIGTERM" and "trials" not in study
    assert study["trials_reported"] >= 1
    assert not (out / "best.toml").exists() and not (out / "trials.csv").exists() and not (out / "fresh").exists()
    again = run([*cmd, "--check-only"])
    assert again.returncode == 2 and "no finished search" in again.stderr and "Traceback" not in again.stderr
    # as an older version left it: best.toml and trials.csv beside the study's record of the interruption
    shutil.copy(cfg, out / "best.toml")
    (out / "trials.csv").write_text("trial,dqn.lr_start,episodes,score,score_min,early_stopped,run_dirs\n")
    again = run([*cmd, "--check-only"])
    assert again.returncode == 2 and "interrupted (SIGTERM)" in again.stderr and "Restart it" in again.stderr
    assert not (out / "fresh").exists()
