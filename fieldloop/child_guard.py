"""Children that die with their parent: ``python -m fieldloop.child_guard PPID -- CMD ...``.

The process bench starts the CAN server, the plant and the runtime in sessions of their own
(so a drill can kill one without the others), which also means a bench killed by SIGKILL would
leave them running, holding their ports. The guard asks Linux to send the child SIGTERM when
its parent dies (``PR_SET_PDEATHSIG``, which survives ``execve``), checks that the parent is
still the one that started it (it may have died before the request), then becomes ``CMD``.
The python-can-remote server is a third-party program, so the guard wraps the command rather
than running inside it. ``prctl`` is called through ctypes: the standard library has no
binding and no maintained package wraps just this call. Elsewhere than Linux the guard only
execs (the children then outlive a killed bench, as before).

The signal follows the parent *thread* that forked the child: start benches from a thread
that lives as long as the bench (the main thread, as the CLI and the tests do).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Sequence

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def guarded(argv: Sequence[str], parent: int | None = None) -> list[str]:
    """``argv`` wrapped so that it ends when process ``parent`` (default: this one) dies."""
    return [sys.executable, "-m", "fieldloop.child_guard", str(os.getpid() if parent is None else parent), "--",
            *argv]


def _die_with(parent: int) -> None:
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent:  # the parent died before the request: nobody will signal us
        sys.exit(f"child_guard: parent {parent} is gone; not starting {' '.join(sys.argv[3:])}")


def main(args: Sequence[str]) -> None:
    if len(args) < 3 or args[1] != "--" or not args[0].isdigit():
        sys.exit("usage: python -m fieldloop.child_guard PPID -- CMD [ARG ...]")
    _die_with(int(args[0]))
    os.execvp(args[2], list(args[2:]))


if __name__ == "__main__":
    main(sys.argv[1:])
