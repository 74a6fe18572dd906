"""Shared fixtures and the rules of the markers (pyproject.toml registers them):

- `pair`: the test starts processes of its own. Enforced: a test that starts a subprocess
  without the mark fails, so `make test-fast` (which leaves out `pair`) stays in-process.
- `realtime`: it flies on the wall clock; under pytest-xdist it is skipped with a reason, as
  `make test` runs these in a second, serial pass (their timing checks must not compete with
  the parallel tests).
- `slow`: more than ~5 s.
Helper functions (paths, a child's environment, `hexftc launch`) are in tests/helpers.py."""

from __future__ import annotations

import functools
import os
import subprocess

import helpers
import pytest

# The longest files first under pytest-xdist (`--dist loadfile` hands files out in collection
# order): a long file left for the end keeps one worker busy while the others idle. Every file
# of more than 6 s of wall time under `-n 3` (tools/pytest_cpu.py), longest first; the other
# files keep their order.
LONGEST_FIRST = (
    "test_mavlink_sitl.py", "test_landing.py", "test_ardupilot_sitl.py", "test_campaign.py",
    "test_link_security_pair.py", "test_sensor_faults_mavlink.py", "test_figures.py",
    "test_failsafe_link.py", "test_bench.py", "test_jit_navigation.py", "test_imu_vote_flight.py",
    "test_fastpath.py", "test_closed_loop.py", "test_jit_plant.py", "test_imu_vote_mavlink.py",
    "test_companion_alone.py", "test_jit_recording.py", "test_sensor_faults.py",
    "test_estimation_reference.py", "test_jit_allocation.py", "test_jit_loops.py",
    "test_sensors.py", "test_mavlink_nrotors.py", "test_estimation.py", "test_paper_map.py",
    "test_jit.py", "test_link_security.py", "test_data.py", "test_acai.py",
    "test_jit_estimation.py",
)  # fmt: skip


def pytest_collection_modifyitems(config, items):  # noqa: ARG001
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        return
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    order = {item: k for k, item in enumerate(items)}  # stable: a file's tests keep their order
    items.sort(key=lambda it: (rank.get(it.path.name, len(rank)), order[it]))
    skip = pytest.mark.skip(reason="real time: run serially (make test's second pass)")
    for item in items:
        if item.get_closest_marker("realtime") is not None:
            item.add_marker(skip)


def _ours(args) -> bool:
    """A process of the project or of a client it tests against (not git, not a shell tool)."""
    argv = [str(a) for a in ([args] if isinstance(args, str | os.PathLike) else args)]
    prog = os.path.basename(argv[0]) if argv else ""
    return any(k in prog for k in ("python", "hexftc", "mavproxy", "dask", "arducopter"))


@pytest.fixture(autouse=True)
def _pair_mark_is_honest(request, monkeypatch):
    """Fail a test that starts a process of the project (or a client: MAVProxy, Dask,
    ArduCopter) without `@pytest.mark.pair`."""
    if request.node.get_closest_marker("pair") is not None:
        yield
        return
    started = []
    init = subprocess.Popen.__init__

    def watched(self, args, *a, **k):
        if _ours(args):
            started.append(args)
        init(self, args, *a, **k)

    monkeypatch.setattr(subprocess.Popen, "__init__", watched)
    yield
    if started:
        pytest.fail(f"started {len(started)} process(es) without @pytest.mark.pair: {started[0]}")


@pytest.fixture
def scenarios():
    """The shipped scenario directory (sitl/scenarios)."""
    return helpers.SCEN


@pytest.fixture
def mavlink2(monkeypatch):
    """MAVLINK20=1 for pymavlink in this test only (the dialect the pair speaks)."""
    monkeypatch.setenv("MAVLINK20", "1")


@pytest.fixture(scope="session")
def shipped_flight(tmp_path_factory):
    """fly(name) -> (trace, summary) of `sim.run(load_scenario(SCEN / name), progress=False)`,
    flown once per test run and shared by every test and xdist worker that asks for the same
    shipped scenario (a file per flight, made under a lock). The arrays are read-only: a test
    that changed them would change them for the others."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):  # the workers' base directories share a parent
        root = root.parent
    return functools.partial(helpers.shipped_flight, root / "shipped-flights")
