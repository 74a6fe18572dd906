"""A child process that goes when its parent goes (Linux: prctl PR_SET_PDEATHSIG).

`die_with_parent(sig)` gives the function to run in the child right after the fork (a Popen
`preexec_fn`, a process pool's `initializer`): the child gets `sig` when the process that
forked it dies, however it dies (kill -9 included), and exits at once if that process is
already gone (it died between the fork and the prctl). None where prctl is not available.
"""

from __future__ import annotations

import ctypes
import os
import sys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(sig: int):
    """The child's set-up (module docstring), or None off Linux."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, not in the child
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def setup() -> None:
        prctl(PR_SET_PDEATHSIG, int(sig))
        if os.getppid() != parent:  # the parent died between the fork and the prctl
            os._exit(1)

    return setup
