"""The sweep on Ray (`--backend ray`) gives the same run directories as the local backend: the --quick plan of the
table and the DQN on both, bit for bit (the sweep starting its own local Ray). The faults (a killed worker, node or
driver) are tests/test_ray_faults.py's, the search tests/test_ray_tune.py's: three files, which pytest-xdist's
--dist loadfile spreads over its workers."""

import json

import pytest
from helpers import assert_same_runs, run_command, run_lines, sweep_cmd

ray = pytest.importorskip("ray", reason="Ray is not installed: pip install -e '.[ray]' (CI installs it)")


@pytest.mark.slow(seconds=190)
def test_the_quick_sweep_gives_the_same_run_directories_on_both_backends(tmp_path):
    """The --quick plan of the DQN (every variant), runs cut to 64 episodes: bit for bit. (The table's runs on Ray
    are compared with the local backend's by tests/test_ray_faults.py, VDN's too; QMIX runs through the same trainer
    command and backend. Left out here to keep the test's time.)"""
    outs, lines = {}, {}
    for backend in ("local", "ray"):
        outs[backend] = tmp_path / backend
        proc = run_command(sweep_cmd("--quick", "--learners", "dqn", "--episodes", 64,
                                     "--backend", backend, "--out", outs[backend]))
        assert proc.returncode == 0, proc.stdout + proc.stderr
        lines[backend] = sorted(line.split()[2] for line in run_lines(proc.stdout))  # one progress line per run
        assert json.loads((outs[backend] / "_sweeps.jsonl").read_text().splitlines()[-1])["backend"] == backend
    names = sorted(p.name for p in outs["local"].iterdir() if "__" in p.name)
    assert len(names) == 5 and names == sorted(p.name for p in outs["ray"].iterdir() if "__" in p.name)
    assert lines["local"] == lines["ray"] == names
    assert_same_runs(outs["ray"], outs["local"], names)
