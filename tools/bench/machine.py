"""The machine the bench ran on: its description and commit (`hexftc.outputs.provenance`), a
speed probe, and the CPU share each section got (the VM's speed and load drift; quote them)."""

from __future__ import annotations

import math
import os
import platform
import resource
import time
from pathlib import Path

from hexftc.model import jit
from hexftc.model.vehicle import Vehicle
from hexftc.outputs import provenance


def git_commit() -> str | None:
    """HEAD commit of the checkout, "+dirty" if hexftc/ or sitl/ have uncommitted changes
    ("hexftc VERSION" outside a checkout)."""
    return provenance.commit_label(provenance.code())


def machine() -> str:
    """CPU model, cores, OS, Python and numpy versions, compiled path, as one string."""
    m, pk = provenance.machine(), provenance.packages()
    return (
        f"{m['cpu']}, {m['cores']} cores, {platform.system()} {platform.release()}, "
        f"Python {pk['python']}, numpy {pk['numpy']}, compiled path: {jit.describe()}"
    )


class CpuShare:
    """CPU time this process (and its finished children) got per wall second of a section:
    ~1 on an idle core for in-process work; well below 1 means other jobs took the CPU and
    wall-clock timings of that section are inflated. Also the whole machine's busy and steal
    fractions (/proc/stat): a busy sibling CPU slows this one down even at share 1.0."""

    @staticmethod
    def _stat():
        """(busy, steal, total) jiffies over all CPUs from /proc/stat, or None."""
        try:
            f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        except (OSError, ValueError):
            return None
        idle = f[3] + (f[4] if len(f) > 4 else 0)
        steal = f[7] if len(f) > 7 else 0
        total = sum(f[:8])
        return total - idle - steal, steal, total

    def __enter__(self):
        self.s0 = self._stat()
        self.w0, self.p0 = time.perf_counter(), time.process_time()
        self.c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        return self

    def __exit__(self, *exc):
        wall = time.perf_counter() - self.w0
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        child = (c1.ru_utime + c1.ru_stime) - (self.c0.ru_utime + self.c0.ru_stime)
        self.value = {
            "wall_s": wall,
            "process": (time.process_time() - self.p0) / wall if wall > 0 else None,
            "children": child / wall if wall > 0 else None,
            "load_end": list(os.getloadavg()),
        }
        s1 = self._stat()
        if self.s0 is not None and s1 is not None and s1[2] > self.s0[2]:
            dt = s1[2] - self.s0[2]
            # whole machine, all CPUs: busy (user+system+irq) and hypervisor steal, of capacity
            self.value["machine_busy"] = (s1[0] - self.s0[0]) / dt
            self.value["machine_steal"] = (s1[1] - self.s0[1]) / dt
        return False


def speed_probe(n: int = 20000, repeats: int = 5) -> float:
    """A fixed pure-Python workload (one attitude-loop step on fixed inputs), min over repeats, us.

    The VM's speed drifts by tens of percent over minutes (same code, same load: this probe
    read 21.7 us and 28.0 us 20 minutes apart); quote it beside the timings to compare runs.
    """
    from hexftc.control.attitude import AttitudeLoop
    from hexftc.model.rotation import euler_to_rot

    enabled, jit.ENABLED = jit.ENABLED, False  # always the pure path: a measure of the machine
    try:
        loop = AttitudeLoop(Vehicle().J)
    finally:
        jit.ENABLED = enabled
    R = euler_to_rot(0.1, -0.05, 0.3)
    args = ((0.5, -0.3, -9.7), R, (0.1, -0.2, 0.3), 0.1, 0.003)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            loop.step(*args)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best
