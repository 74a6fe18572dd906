"""`python tools/bench.py [--quick] [--json FILE] [--markdown FILE] [--skip-mavlink]`.

Launcher of the benchmark package tools/bench/ (its __init__ says what each part measures).
Run as a script, this file's directory is on sys.path, so `bench` below is that package (a
package directory takes precedence over a module of the same name).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench.suite import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
