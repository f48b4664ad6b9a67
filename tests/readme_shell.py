"""A new user's shell for the README's quick commands (tests/test_readme.py): each `python -m MODULE ARGS` or
`python SCRIPT ARGS` line runs as that command does, in a child process of its own with the user's environment,
and exits with its code. What the children share is only what this process imported before forking them (Python,
numpy, numba's compiled-code machinery, torch, matplotlib and the package): each command starts from that same
state, so no command sees another's modules, globals or signal handlers, and none pays the 2 to 4 s of CPU that
importing them costs (24 commands: about a minute of the suite's CPU).

    python tests/readme_shell.py LOG_DIR CMD_JSON...   # one JSON line per command: {"cmd", "rc", "log", "cpu_s", "wall_s"}
"""

import json
import os
import runpy
import shlex
import sys
import time
from pathlib import Path


def warm() -> None:
    """Import what the commands import, and let numba set up its compiler context once (its first cached call)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401
    import numba
    import torch  # noqa: F401

    import uavbs_marl.experiment  # noqa: F401  (the package: the world, the learners' registry, the references)

    @numba.njit(cache=False)
    def one(x):
        return x + 1

    one(1)


def run_one(line: str, log: Path) -> tuple[int, float]:
    """Fork, run `line` in the child as the interpreter would; return its exit code and CPU seconds (its own and
    its children's that it waited for)."""
    args = shlex.split(line)
    assert args[0] == "python", line
    pid = os.fork()
    if pid == 0:  # the child: the command's own process
        code = 1
        try:
            fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            if args[1] == "-m":
                sys.argv = [args[2], *args[3:]]
                runpy.run_module(args[2], run_name="__main__", alter_sys=True)
            else:
                sys.argv = args[1:]
                sys.path.insert(0, str(Path(args[1]).resolve().parent))
                runpy.run_path(args[1], run_name="__main__")
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            if isinstance(exc.code, str):
                print(exc.code, file=sys.stderr)
        except BaseException:  # noqa: BLE001  (a traceback is the command's failure, shown in its log)
            import traceback

            traceback.print_exc()
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    _, status, usage = os.wait4(pid, 0)
    return os.waitstatus_to_exitcode(status), usage.ru_utime + usage.ru_stime


def main() -> int:
    logs = Path(sys.argv[1])
    logs.mkdir(parents=True, exist_ok=True)
    sys.path.insert(0, os.getcwd())  # `python -m benchmarks.run` from the repository root
    warm()
    for i, line in enumerate(json.loads(a) for a in sys.argv[2:]):
        log = logs / f"{i:02d}.log"
        t0 = time.monotonic()
        rc, cpu_s = run_one(line, log)
        print(json.dumps({"cmd": line, "rc": rc, "log": str(log), "cpu_s": round(cpu_s, 2),
                          "wall_s": round(time.monotonic() - t0, 2)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
