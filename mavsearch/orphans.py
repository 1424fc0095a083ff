"""Child processes that do not outlive the process that started them.

A process killed with SIGKILL cleans nothing up: its emulator (``demo``) or its pool
workers (``sweep``) would run on, or wait forever for work that never comes. On Linux the
kernel can signal a child when its parent dies (``prctl(PR_SET_PDEATHSIG)``).
"""

from __future__ import annotations

import contextlib
import ctypes
import signal

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(sig: signal.Signals = signal.SIGTERM) -> None:
    """Called in the child: the kernel sends it ``sig`` when its parent dies.

    Elsewhere than Linux this does nothing (the parent's cleanup on exit still holds).
    """
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
