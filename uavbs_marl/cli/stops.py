"""Ctrl-C and SIGTERM in a command that has no checkpoint to write (`evaluate`, `maps`, `generalise`, `reference`):
one line and exit status 130, as `train` ends a stop in its setup, never a traceback.

    @stoppable("evaluate")
    def main(argv=None) -> int: ...

The signal raises `experiment.SetupStopped` wherever the command is (its loops and numpy calls return to Python
within seconds), the command's `with` blocks release what they hold (a run directory's lock) and its files are
written atomically, so a stop leaves every file whole: as it was, or as the command finished it.
"""

from __future__ import annotations

import functools
import signal
import sys

from ..experiment import SetupStopped, setup_stop

EXIT_STOPPED = 130  # 128 + SIGINT, what a shell reports for a program that Ctrl-C stopped


def stoppable(program: str):
    """Wrap a command's `main(argv) -> int` so that a stop ends it with one line on stderr and EXIT_STOPPED."""
    def wrap(main):
        @functools.wraps(main)
        def stoppable_main(argv=None) -> int:
            received: list[int] = []
            try:
                with setup_stop(received):
                    return main(argv)
            except SetupStopped as stop:
                signum = stop.signum
            except KeyboardInterrupt:  # a Ctrl-C before the handlers were in place, or after they were restored
                signum = signal.SIGINT
            except Exception:
                if not received:  # no stop came: the command's own error
                    raise
                signum = received[-1]  # what the stop became on its way out (numba's SystemError, for one)
            print(f"{signal.Signals(signum).name}: {program} stopped before it finished; every file it writes is "
                  "whole (as it was, or finished)", file=sys.stderr, flush=True)
            return EXIT_STOPPED

        return stoppable_main

    return wrap
