"""Hides the simulator (`sitl`) from a companion process: on PYTHONPATH, Python imports this
module at start-up; in a process started as `-m hexftc.companion.process` (or `hexftc
companion`), any import of `sitl` or `sitl.*` raises ImportError, as on a companion computer
where the simulator is not installed. It notes each process it guarded in
$HEXFTC_HIDE_SITL_LOG (one line per process), so a test can tell that it was in force."""

import os
import sys

_argv = " ".join(getattr(sys, "orig_argv", sys.argv))
if "hexftc.companion.process" in _argv or " companion" in _argv:

    class _NoSitl:
        @staticmethod
        def find_spec(name, path=None, target=None):  # noqa: ARG004
            if name == "sitl" or name.startswith("sitl."):
                raise ImportError(f"{name}: hidden (the companion runs without the simulator)")
            return None

    sys.meta_path.insert(0, _NoSitl())
    _log = os.environ.get("HEXFTC_HIDE_SITL_LOG")
    if _log:
        with open(_log, "a") as fh:
            fh.write(f"{os.getpid()} {_argv}\n")
