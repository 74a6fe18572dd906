"""Where the test suite's CPU goes: a pytest plugin and its report.

The suite is CPU-bound on a 2-core machine (`make test` keeps both cores busy), so wall time
per test says little: a test waiting for a core looks slow. This records, per test, the CPU of
the pytest process and of the child processes it reaped (`hexftc launch` and its plant and
companion, MAVProxy, ...), one JSON line per test, one file per process (xdist workers too):

    HEXFTC_TEST_CPU_DIR=/tmp/cpu .venv/bin/pytest -p pytest_cpu -n auto -m "not realtime"
    .venv/bin/python tools/pytest_cpu.py /tmp/cpu [--top 40]

A child's CPU counts where it was reaped: a module fixture's processes land on the test that
ends the module. Processes nobody waits for (a Dask worker's children) are not counted.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import sys
import time
from pathlib import Path

import pytest


def _cpu() -> tuple[float, float]:
    s = resource.getrusage(resource.RUSAGE_SELF)
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime, c.ru_utime + c.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):  # noqa: ARG001
    out = os.environ.get("HEXFTC_TEST_CPU_DIR")
    if not out:
        yield
        return
    a, w = _cpu(), time.perf_counter()
    yield
    b = _cpu()
    row = {"id": item.nodeid, "self_s": b[0] - a[0], "children_s": b[1] - a[1],
           "wall_s": time.perf_counter() - w}  # fmt: skip
    Path(out).mkdir(parents=True, exist_ok=True)
    with open(Path(out) / f"{os.getpid()}.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")


def report(directory: Path, top: int) -> str:
    rows = [json.loads(line) for p in sorted(directory.glob("*.jsonl")) for line in p.open()]
    if not rows:
        return f"no records in {directory}"
    cpu = lambda r: r["self_s"] + r["children_s"]  # noqa: E731
    total = sum(map(cpu, rows))
    own, kids = sum(r["self_s"] for r in rows), sum(r["children_s"] for r in rows)
    head = f"{len(rows)} tests, CPU {total:.1f} s (in pytest {own:.1f} s, "
    head += f"in its children {kids:.1f} s)"
    lines = [head, "", "by file:"]
    by_file: collections.Counter = collections.Counter()
    for r in rows:
        by_file[r["id"].split("::")[0]] += cpu(r)
    lines += [f"  {s:7.1f} s  {f}" for f, s in by_file.most_common(top)]
    lines += ["", "by test (self, children, wall):"]
    for r in sorted(rows, key=cpu, reverse=True)[:top]:
        lines.append(f"  {r['self_s']:6.1f} {r['children_s']:6.1f} {r['wall_s']:6.1f}  {r['id']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("directory", type=Path, help="HEXFTC_TEST_CPU_DIR of a run")
    ap.add_argument("--top", type=int, default=30, help="rows per table (default 30)")
    a = ap.parse_args(argv)
    if not a.directory.is_dir():
        print(f"pytest_cpu: {a.directory}: not a directory", file=sys.stderr)
        return 2
    print(report(a.directory, a.top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
