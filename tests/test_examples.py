"""Each example runs as a user would run it (python examples/X.py --quick) and says it worked."""

import ast
import math
import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"

# the line (or lines) of output that tell the example did what it shows
KEY_LINES = {
    "supersuit_vector": ["supersuit vector env OK: True",
                         "episodes ended after exactly T = 50 steps in every copy: True",
                         "rewards match the unwrapped env (same seeds and actions): True"],
    "pettingzoo_conversions": ["round trips match the raw env: True", "max_cycles_test (max_cycles = flight_time): passed",
                               "render_test (rgb_array, human): passed"],
    "external_learner": ["learned beats random: True"],
    # the libraries' examples: in quick mode they show that they run (a full run shows the learning)
    "sb3_ppo": ["SB3 check_env: passed", "learned beats random: "],
    "rllib_ppo": ["RLlib multi-agent env checker: passed", "learned beats random: "],
    "torchrl_reinforce": ["TorchRL check_env_specs: passed", "learned beats random: "],
    "tianshou_dqn": ["random allowed moves (Tianshou baseline)", "learned beats random: "],
    # BenchMARL's venv only (.venv-benchmarl): tests/test_benchmarl.py runs it there and checks it beats random
    "benchmarl_mappo": ["learned beats random: True"],
    # offline RL on a Minari dataset (the offline extra): d3rlpy's loader, then BC and CQL scored by minari
    "d3rlpy_offline": ["loaded through minari.load_dataset: ", "aligned: True", "normalized score, the dataset's own flights: ",
                       "normalized score, discrete BC: ", "normalized score, discrete CQL: "],
}
LIBRARY = {"benchmarl_mappo": "benchmarl", "sb3_ppo": "sb3_contrib", "rllib_ppo": "ray.rllib", "torchrl_reinforce": "torchrl", "tianshou_dqn": "tianshou",
           "d3rlpy_offline": "d3rlpy"}

# about 50 s on a loaded machine (d3rlpy_offline: importing torch, d3rlpy and scikit-learn, and building two
# networks, most of it): pytest -m "not slow" (make test-fast) leaves them out
SLOW = {"tianshou_dqn", "d3rlpy_offline"}
RATES = ("external_learner", "benchmarl_mappo")  # examples scored by mean sum rate on our world, not by returns
SCORED = ("d3rlpy_offline",)  # scored by minari's normalised score (1: the certified optimum, 0: random flights)


def run_example(name):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, str(EXAMPLES / f"{name}.py"), "--quick"], capture_output=True,
                          text=True, cwd=ROOT, env=env, timeout=300)


def test_every_example_is_tested():
    assert sorted(p.stem for p in EXAMPLES.glob("*.py")) == sorted(KEY_LINES)


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n
                                  for n in sorted(KEY_LINES)])
def test_example_runs(name):
    if name in LIBRARY:
        pytest.importorskip(LIBRARY[name], reason=f"{LIBRARY[name]} is not installed: pip install -e '.[interop]'")
    proc = run_example(name)
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout}\n{proc.stderr}"
    for line in KEY_LINES[name]:
        assert line in proc.stdout, f"{name}: {line!r} not in output:\n{proc.stdout}"
    returns = [float(v) for v in re.findall(r"mean (?:team |episode )?return, [^:]+: (-?[0-9.]+)", proc.stdout)]
    if name in SCORED:  # the dataset's own flights score about 1 (the optimum's), the learners a finite number
        scores = dict(re.findall(r"normalized score, ([^:]+): (-?[0-9.]+)", proc.stdout))
        assert set(scores) == {"the dataset's own flights", "discrete BC", "discrete CQL"}, proc.stdout
        assert all(map(math.isfinite, map(float, scores.values())))
        assert abs(float(scores["the dataset's own flights"]) - 1.0) < 0.05
    elif name in LIBRARY and name not in RATES:  # the random baseline and the trained policy, both measured
        assert len(returns) == 2 and all(map(math.isfinite, returns)), proc.stdout
    if name in RATES:  # flown on our world: mean sum rates
        rates = dict(re.findall(r"mean sum rate, (random moves|learned policy):\s+([0-9.]+)", proc.stdout))
        assert float(rates["learned policy"]) > float(rates["random moves"])


def test_external_learner_uses_only_the_public_api():
    """The outside learner imports from uavbs_marl only what a user would: Scenario and uavbs_v0."""
    tree = ast.parse((EXAMPLES / "external_learner.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "uavbs_marl":
            imported |= {(node.module, a.name) for a in node.names}
        elif isinstance(node, ast.Import):
            assert not any(a.name.startswith("uavbs_marl") for a in node.names)
    assert imported == {("uavbs_marl", "Scenario"), ("uavbs_marl.envs", "uavbs_v0")}
    # and the env only through the ParallelEnv interface: no reach into its world or private parts
    source = (EXAMPLES / "external_learner.py").read_text()
    assert ".world" not in source and "unwrapped" not in source and "._" not in source
