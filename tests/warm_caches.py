"""Compile the package's cached numba code once, before pytest-xdist starts its workers (tests/conftest.py runs
this on the controller). A fresh clone has no numba cache: without this, each worker, and each trainer that a
sweep starts before a first one has written the cache, compiles the same functions, minutes of CPU on a loaded
2-core machine. Only a speed-up: tests/conftest.py goes on if this fails. Once warm (a mark in numba's cache
folder), it returns at once.

Two parts, each in its own process at the same time (numba compiles on one core): the learners' code through the
public commands (the table's compiled training loop and the DQN over the world's batch step, the evaluation's
Monte Carlo with fading) with tests/test_fast_path.py's own compiled loop, and the references' (the N = 1 DP, the
joint DP's pair rates on shared links with their interference tables and the scoring of given cells, the N = 3
bracket's best response and Lagrangian bound). Cold, measured alone here: the references' part 58 s, the learners'
44 s, both at once 64 s (with the test's loop in the references' part: 75 s and 26 s alone, 87 s at once). A
function compiled by both parts would be compiled twice: the references' part compiles the world's batch step
first, and the learners' part, which needs it after the table's training loop, then reads it."""

import contextlib
import fcntl
import io
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

from helpers import NO_FIGURES, small_config, tiny_3x3  # noqa: E402
from helpers import numba_warm_marker as marker  # noqa: E402


def learners() -> int:
    import numpy as np
    from test_fast_path import fly

    from uavbs_marl.envs.world import World
    from uavbs_marl.evaluate import main as evaluate
    from uavbs_marl.train import main as train

    with tempfile.TemporaryDirectory(prefix="uavbs-warm-") as tmp:
        tmp = Path(tmp)
        codes = [train(["--config", str(small_config(tmp, NO_FIGURES)), "--episodes", "16", "--out", str(tmp / "one"),
                        "--quiet"])]
        # the Monte Carlo evaluation with fading (sampled rates): the first test to evaluate compiled it in CI
        with contextlib.redirect_stdout(io.StringIO()):
            codes.append(evaluate([str(tmp / "one"), "--episodes", "10"]))
    # tests/test_fast_path.py's loop (it inlines the world's step: compiled on its own, not read from the step's)
    world = World(tiny_3x3(), 2)
    world.reset(seed=0)
    T, n = world.scenario.flight_time, world.n_uavs
    fly(np.zeros((T, 2, n), dtype=np.int64), np.zeros((2, n), dtype=np.int64), world.state, world.static, world.out,
        np.zeros((T, 2, n)))
    return max(codes)


def references() -> int:
    import numpy as np

    from uavbs_marl.envs.world import World
    from uavbs_marl.references.bracket import certify
    from uavbs_marl.references.joint import joint_optimum_2, team_rate
    from uavbs_marl.references.optimal import optimal_single

    # the world's batch step first: the learners' part reaches it after the table's training loop, and reads it
    world = World(tiny_3x3(), 2)
    world.reset(seed=0)
    world.step(np.zeros((2, world.n_uavs), dtype=np.int64))
    world.action_masks()
    optimal_single(tiny_3x3(landing=((0, 0),)))
    shared = tiny_3x3(links="shared")
    joint_optimum_2(shared)
    team_rate(shared, np.zeros((1, 2, 2), dtype=np.int64))  # the world's scoring of given cells (shared links)
    certify(tiny_3x3(T=6, landing=((0, 0), (1, 0), (2, 0))), cache=False)
    return 0


PARTS = {"learners": learners, "references": references}


def main(argv: list[str]) -> int:
    if argv:
        return PARTS[argv[0]]()
    if marker().exists():
        return 0
    # One warming at a time (`make test` starts BenchMARL's venv's tests beside the suite, and both warm the one
    # cache of these sources): the second waits for the first, then finds the mark and compiles nothing.
    marker().parent.mkdir(parents=True, exist_ok=True)
    with open(marker().parent / ".warming.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if marker().exists():
            return 0
        procs = [subprocess.Popen([sys.executable, __file__, part]) for part in PARTS]
        codes = [p.wait() for p in procs]
        if max(codes) == 0:
            marker().touch()
    return max(codes)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
