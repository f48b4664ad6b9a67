"""Issue 42, part 4: no tracebacks. Ctrl-C in `evaluate`, `maps --baseline`, `generalise` and `reference` ends
with one line and exit status 130, as in `train` (`cli.stops`); `report` names a summary.json whose numbers are
not numbers; the Python API names the argument of a wrong type."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import fake_run

from uavbs_marl import Scenario, experiment, report, rundir
from uavbs_marl.config import config_from_dict
from uavbs_marl.validation import ConfigError

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
# a family of small maps, one UAV (tests/test_pool.py's), with many held-out maps: each map's references take
# milliseconds, so that scoring it takes seconds
FAMILY = {
    "scenario": {"name": "tiny", "width": 7, "height": 7, "flight_time": 14, "landing": [[0, 0]],
                 "family": {"kind": "uniform", "users": [1, 3], "obstacles": [0, 2], "obstacle_side": [1, 2],
                            "held_out": 400}},
    "env": {"observation": "map", "map_pool": 8, "map_refresh": 2},
    "train": {"agent": "ippo", "figures": False},
    "ippo": {"n_envs": 16, "episodes": 32, "hidden": 16, "epochs": 1, "minibatches": 2},
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A paper run (tabular, a few episodes) for evaluate, and a family run for generalise."""
    root = tmp_path_factory.mktemp("stops")
    paper = root / "paper"
    cfg = experiment.resolve(None, n_uavs=1, agent="tabular", episodes=50)
    cfg.train.figures = False
    assert experiment.run(cfg, paper, quiet=True)
    family = root / "family"
    assert experiment.run(experiment.resolve(FAMILY), family, quiet=True)
    return {"paper": paper, "family": family, "cache": root / "references"}


COMMANDS = {  # argv, and the output that says the work has begun (stream, text)
    "reference": (lambda r: ["reference", str(CONFIGS / "fleet_n8.toml"), "--no-cache"], ("stdout", "N = 8")),
    "maps --baseline": (lambda r: ["maps", str(CONFIGS / "family_clusters_n3.toml"), "--baseline"],
                        ("stdout", "training split")),
    "evaluate": (lambda r: ["evaluate", str(r["paper"]), "--episodes", "300000"], ("stderr", "flying")),
    "generalise": (lambda r: ["generalise", str(r["family"]), "--maps", "400"], ("stderr", "scoring on")),
}


def files(run: Path) -> dict:
    """A run directory's files and their contents, but its lock file (which evaluate's lock rewrites)."""
    return {p: p.read_bytes() for p in run.rglob("*") if p.is_file() and p.name != rundir.LOCK}


# each command stopped by Ctrl-C, and one of them by SIGTERM (the same handler: each start costs seconds of imports)
@pytest.mark.parametrize("command, sig", [(c, signal.SIGINT) for c in COMMANDS] + [("evaluate", signal.SIGTERM)])
def test_a_stop_in_a_command_is_one_line_and_exit_130(runs, tmp_path, command, sig):
    argv, (stream, marker) = COMMANDS[command]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "UAVBS_REFERENCE_CACHE": str(tmp_path / "references")}
    before = files(runs["paper"]) if command == "evaluate" else {}
    program, *rest = argv(runs)  # `uavbs PROGRAM ...` is `python -m uavbs_marl.PROGRAM ...`
    proc = subprocess.Popen([sys.executable, "-m", f"uavbs_marl.{program}", *rest], cwd=tmp_path, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    seen = []
    pipe = proc.stdout if stream == "stdout" else proc.stderr
    for line in pipe:  # wait on the command's own progress, never on a clock
        seen.append(line)
        if marker in line:
            break
    else:
        pytest.fail(f"{command} ended (exit {proc.wait()}) without printing {marker!r}: {''.join(seen)}")
    proc.send_signal(sig)
    out, err = proc.communicate()
    err = (err if stream == "stdout" else "".join(seen[-1:]) + err)
    assert proc.returncode == 130, (out, err)
    assert "Traceback" not in err and "Error" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"{signal.Signals(sig).name}: {command.split()[0]} stopped"), err
    if command == "evaluate":  # nothing half written: the run directory as it was, its lock released
        assert files(runs["paper"]) == before and rundir.holder_pid(runs["paper"]) is None
        assert not (runs["paper"] / "evaluation.json").exists()
    assert not [p for p in tmp_path.rglob("*.tmp*")]


def summary_edited(tmp_path: Path, edit) -> Path:
    run = fake_run(tmp_path / "runs" / "run")
    s = json.loads((run / "summary.json").read_text())
    edit(s)
    (run / "summary.json").write_text(json.dumps(s))
    return run


@pytest.mark.parametrize("edit, named", [
    (lambda s: s.update(reference={}), "reference.random_mean_sum_rate"),
    (lambda s: s["reference"].update(random_mean_sum_rate="0.6"), "reference.random_mean_sum_rate"),
    (lambda s: s["reference"].update(random_mean_sum_rate=float("nan")), "reference.random_mean_sum_rate"),
    (lambda s: s["learners"]["tabular"].update(mean_sum_rate="0.8"), "mean_sum_rate"),
    (lambda s: s["learners"]["tabular"].update(mean_sum_rate=None), "mean_sum_rate"),
    (lambda s: s["learners"]["tabular"].update(wall_time_s="fast"), "wall_time_s"),
    (lambda s: s["learners"]["tabular"].update(collisions=[1]), "collisions"),
    (lambda s: s["learners"]["tabular"].update(landed="yes"), "landed"),
    (lambda s: s["learners"]["tabular"].update(trajectory="x"), "trajectory"),
    (lambda s: s["learners"]["tabular"]["trajectory"].update(uav_0=[[0, 0]]), "trajectory"),
])
def test_report_names_a_summary_whose_numbers_are_not_numbers(tmp_path, capsys, edit, named):
    """A damaged run among good ones stops the report (no table from fewer runs) in one line that names the file
    and the key; nothing is written and the good run is left as it was."""
    run = summary_edited(tmp_path, edit)
    good = fake_run(tmp_path / "runs" / "good", seed=1)
    before = files(good)
    assert report.main([str(tmp_path / "runs"), "--figures", str(tmp_path / "figures")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    (line,) = err.strip().splitlines()
    assert line.startswith("error: ") and str(run / "summary.json") in line and named in line
    assert str(good) not in err and files(good) == before and not (tmp_path / "figures").exists()


# ------------------------------------------------------------------ the Python API


@pytest.mark.parametrize("kwargs, named", [
    ({"width": "15"}, "width"), ({"flight_time": 12.5}, "flight_time"), ({"snr_db": "loud"}, "snr_db"),
    ({"users": "nowhere"}, "users"), ({"landing": 3}, "landing"), ({"fading": "yes"}, "fading"),
    ({"name": 7}, "name"), ({"obstacles": [[1, 2]]}, "obstacles"),
])
def test_a_scenario_of_wrong_types_names_the_argument(kwargs, named):
    with pytest.raises(ConfigError, match=named) as info:
        Scenario.paper().replace(**kwargs)
    assert "\n" not in str(info.value)


def test_a_scenario_takes_numpy_numbers_and_arrays():
    sc = Scenario.paper()
    same = sc.replace(width=np.int64(sc.width), snr_db=np.float32(sc.snr_db), flight_time=np.int32(sc.flight_time),
                      users=np.asarray(sc.users), fading=np.bool_(sc.fading))
    assert same.to_dict() == sc.replace(snr_db=float(np.float32(sc.snr_db))).to_dict()


@pytest.mark.parametrize("call, named", [
    (lambda: experiment.resolve(3.5), "config"),
    (lambda: experiment.resolve(["configs/paper_n2.toml"]), "config"),
    (lambda: experiment.resolve(None, seed="3"), "seed"),
    (lambda: experiment.resolve(None, seed=1.5), "seed"),
    (lambda: experiment.resolve(None, n_uavs="2"), "n_uavs"),
    (lambda: experiment.resolve(None, episodes=[10]), "episodes"),
    (lambda: experiment.resolve(None, agent=3), "agent"),
])
def test_resolve_names_an_argument_of_a_wrong_type(call, named, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match=named) as info:
        call()
    assert "\n" not in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_resolve_takes_a_str_path_and_numpy_numbers():
    cfg = experiment.resolve(str(CONFIGS / "paper_n2.toml"), seed=np.int64(3), n_uavs=np.int32(2),
                             episodes=np.int64(100), agent="tabular")
    assert (cfg.train.seed, cfg.scenario.n_uavs, cfg.tabular.episodes) == (3, 2, 100)
    assert type(cfg.train.seed) is int


@pytest.mark.parametrize("call, named", [
    (lambda out: experiment.run("configs/paper_n1.toml", out), "cfg"),
    (lambda out: experiment.run({"train": {}}, out), "cfg"),
    (lambda out: experiment.run(experiment.resolve(None, n_uavs=1), 5), "run_dir"),
    (lambda out: experiment.run(experiment.resolve(None, n_uavs=1), out, force="no"), "force"),
])
def test_run_names_an_argument_of_a_wrong_type_and_leaves_nothing(call, named, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises((ConfigError, TypeError), match=named) as info:
        call(tmp_path / "out")
    assert "\n" not in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_run_takes_a_str_path(tmp_path):
    cfg = experiment.resolve(config_from_dict({"train": {"agent": "tabular", "figures": False}}), n_uavs=1, episodes=20)
    assert experiment.run(cfg, str(tmp_path / "run"), quiet=True)
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["learners"]["tabular"]["finished"]
