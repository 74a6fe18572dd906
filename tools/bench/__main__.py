"""`python -m tools.bench [--quick] [--json FILE] ...` from the repository root."""

from .suite import main

if __name__ == "__main__":
    raise SystemExit(main())
