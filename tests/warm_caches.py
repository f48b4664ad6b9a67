"""Compile the package's cached numba code once, before pytest-xdist starts its workers (tests/conftest.py runs
this on the controller). A fresh clone has no numba cache: without this, each worker, and each trainer that a
sweep starts before a first one has written the cache, compiles the same functions, minutes of CPU on a loaded
2-core machine. Tiny runs through the public commands: the N = 1 references, the table and the DQN (the world's
batch step) and the evaluation's Monte Carlo with fading, then two UAVs on orthogonal and on shared links (the joint references, the SINR). Only a speed-up:
tests/conftest.py goes on if this fails. Once warm (a mark in numba's cache folder), it returns at once."""

import contextlib
import io
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from helpers import numba_warm_marker as marker  # noqa: E402
from helpers import small_config  # noqa: E402

from uavbs_marl.evaluate import main as evaluate  # noqa: E402
from uavbs_marl.train import main as train  # noqa: E402

TWO = """
[scenario]
name = "warm2"
width = 3
height = 3
flight_time = 4
users = [[0.2, 2.8], [2.9, 0.4]]
obstacles = []
landing = [[0, 0], [1, 0]]
cell_size = 10.0
"""


def main() -> int:
    if marker().exists():
        return 0
    with tempfile.TemporaryDirectory(prefix="uavbs-warm-") as tmp:
        tmp = Path(tmp)
        codes = [train(["--config", str(small_config(tmp)), "--episodes", "16", "--out", str(tmp / "one"), "--quiet"])]
        # the Monte Carlo evaluation with fading (sampled rates): the first test to evaluate compiled it in CI
        with contextlib.redirect_stdout(io.StringIO()):
            codes.append(evaluate([str(tmp / "one"), "--episodes", "10"]))
        for links in ("orthogonal", "shared"):
            cfg = tmp / f"{links}.toml"
            cfg.write_text(TWO + f'links = "{links}"\n[env]\nn_uavs = 2\n')
            codes.append(train(["--config", str(cfg), "--agent", "tabular", "--episodes", "16",
                                "--out", str(tmp / links), "--quiet"]))
    if max(codes) == 0:
        marker().touch()
    return max(codes)


if __name__ == "__main__":
    sys.exit(main())
