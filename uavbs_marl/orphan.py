"""A child process that does not outlive its supervisor: `guarded(cmd)`.

Used by the sweep's local backend (each trainer) and its Ray backend (each task's trainer).
"""

from __future__ import annotations

import os
import sys

# Runs first in each trainer's process on Linux, then becomes the trainer (exec; the setting survives it): the
# kernel sends the trainer SIGTERM when the sweep dies, even by SIGKILL, so no trainer goes on unsupervised, and
# SIGTERM makes it write its checkpoint and exit as a Ctrl-C would. Chosen over the trainer polling os.getppid(),
# which needs a thread in the trainer and notices late, and over a preexec_fn, which runs between fork and exec
# where the sweep's other threads (numpy's) make it unsafe. Elsewhere (macOS has no PR_SET_PDEATHSIG) the trainers
# of a killed sweep end with their run, and the run directory's lock keeps a rerun from racing them.
ORPHAN_GUARD = """\
import ctypes, os, signal, sys
try:
    ctypes.CDLL(None).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
except (OSError, AttributeError):
    pass
if os.getppid() != int(sys.argv[1]):  # the sweep died before the line above took effect
    sys.exit(143)
os.execv(sys.executable, [sys.executable] + sys.argv[2:])
"""


def guarded(cmd: list[str]) -> list[str]:
    """cmd (a Python command line) behind ORPHAN_GUARD where Linux offers it."""
    if not sys.platform.startswith("linux"):
        return cmd
    return [cmd[0], "-c", ORPHAN_GUARD, str(os.getpid()), *cmd[1:]]
