"""Engines: where the cases fly. Each case is one deterministic in-process simulation
(`run_case`), so every engine gives the same numbers.

- `run_local`: a `concurrent.futures.ProcessPoolExecutor` on this machine, each worker loading
  the compiled kernels once (initializer) and ignoring SIGINT (the parent decides). A worker
  killed by a signal breaks the pool: the cases it and the other workers were flying are put
  back and a fresh pool continues (a case that breaks the pool `MAX_ATTEMPTS` times is an error).
- `run_dask`: the same function on an existing Dask cluster (`dask.distributed`): Dask does the
  distribution, and reschedules the tasks of a lost worker (a task that kills
  `distributed.scheduler.allowed-failures` workers is an error).

Both call `sink.result(case, result)` / `sink.error(case, text)` in the calling process as
cases complete (the caller writes the files), and honour a `Stopper`: first SIGINT, stop
submitting and finish the cases in flight (local) or drop them (Dask); second SIGINT or a
SIGTERM, abandon the cases in flight at once.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
import tomllib
from collections import Counter, deque
from concurrent.futures import FIRST_COMPLETED, CancelledError, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from hexftc.campaign.spec import ARDUCOPTER

MAX_ATTEMPTS = 3  # local pool: a case in flight when the pool broke this often is an error
_WARM = False  # this process has loaded the kernels
_PROVENANCE = None  # this process's code, packages and machine (`provenance.base()`)


def _warm(toml_text: str) -> None:
    """Once per worker process: load the kernels, and collect the provenance's base (git and
    package versions: 30-150 ms a case otherwise; the code a worker runs is what it loaded)."""
    global _WARM, _PROVENANCE
    if _WARM:
        return
    from hexftc.outputs import provenance
    from hexftc.scenario import parse_scenario
    from hexftc.sim import warm_up

    warm_up(parse_scenario(tomllib.loads(toml_text), name="warm-up"))
    _PROVENANCE = provenance.base()
    _WARM = True


def init_worker(warm_toml: str | None = None) -> None:
    """Local pool initializer: Ctrl-C is the parent's to handle, SIGTERM ends the worker (the
    parent's `Stopper` handlers are not inherited); load the kernels once."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if warm_toml is not None:
        _warm(warm_toml)


def run_case(case_id: str, toml_text: str, sha256: str, estimator: str | None = None) -> dict:
    """Fly one case file's text exactly as `hexftc sim` flies the file (no full trace, no
    shadow estimator: neither changes the flight), or, for estimator "arducopter", as
    `hexftc ardupilot` flies it (ArduCopter SITL from $HEXFTC_ARDUCOPTER; the worker's own
    ArduPilot instance, the first whose ports are free). Returns {case_id, case_sha256, summary,
    wall_s, cpu_s, pid, t0}; wall_s and cpu_s exclude the kernel loading of the worker's first
    case (cpu_s, the process's CPU time, is what a loaded machine does not inflate); pid and t0
    (time.monotonic() at the start: the same clock in every process of this machine) place the
    case on the worker's timeline (tools/bench_campaign.py)."""
    from hexftc import sim
    from hexftc.outputs.files import jsonable
    from hexftc.scenario import parse_scenario

    _warm(toml_text)
    c0, t0, m0 = time.process_time(), time.perf_counter(), time.monotonic()
    scenario = parse_scenario(tomllib.loads(toml_text), name=case_id)
    if estimator == ARDUCOPTER:
        summary = _fly_arducopter(scenario)
    else:
        _, summary = sim.run(
            scenario,
            shadow_estimator=False,
            progress=False,
            warm=False,
            trace=False,
            provenance_base=_PROVENANCE,
        )
    return {
        "case_id": case_id,
        "case_sha256": sha256,
        "summary": jsonable(summary),
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
        "pid": os.getpid(),
        "t0": m0,
    }


def _fly_arducopter(scenario) -> dict:
    """The summary of `hexftc ardupilot` on the case (no files); RuntimeError if it could not
    fly it to its end (the sink records the case as an error, the campaign goes on)."""
    from hexftc.ardupilot.driver import run

    lines: list[str] = []
    rc, summary = run(
        scenario, None, figures=False, signals=False, log=lambda *a, **k: lines.append(str(a[0]))
    )
    if rc != 0 or summary is None:
        raise RuntimeError(f"hexftc ardupilot exit {rc}: {' | '.join(lines)[-2000:]}")
    return summary


class Stopper:
    """SIGINT / SIGTERM handling for the duration of a `with` block (main thread only)."""

    def __init__(self, log=None) -> None:
        self.stopping = False  # stop submitting
        self.abandon = False  # drop the cases in flight too
        self._log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self._old = {}

    def _handle(self, signum, frame) -> None:  # noqa: ARG002
        if signum == signal.SIGTERM or self.stopping:
            self.stopping = self.abandon = True
            self._log("campaign: abandoning the cases in flight")
        else:
            self.stopping = True
            self._log("campaign: stopping, no new case starts (Ctrl-C again: abandon the rest)")

    def __enter__(self) -> Stopper:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def _terminate(ex: ProcessPoolExecutor) -> None:
    """Abandon the cases in flight: SIGTERM to the pool's processes (None after a shutdown)."""
    for p in list((getattr(ex, "_processes", None) or {}).values()):
        try:
            p.terminate()
        except (OSError, AttributeError):
            pass


def run_local(cases, workers: int, sink, stopper: Stopper) -> None:
    """Fly `cases` on a local process pool of `workers` processes."""
    if not cases:
        return
    ctx = multiprocessing.get_context("forkserver")
    # the workers fork from a forkserver that has loaded the kernels (ignored if it runs already)
    ctx.set_forkserver_preload(["hexftc.campaign.preload"])
    queue = deque(cases)
    attempts: Counter = Counter()
    warm_toml = cases[0].toml
    while queue and not stopper.stopping:
        ex = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=init_worker, initargs=(warm_toml,)
        )
        inflight: dict = {}
        broken = False
        try:
            while queue or inflight:
                if stopper.abandon:
                    return
                while queue and not broken and not stopper.stopping and len(inflight) < 2 * workers:
                    c = queue.popleft()
                    est = c.inputs["estimator"]
                    inflight[ex.submit(run_case, c.case_id, c.toml, c.sha256, est)] = c
                if stopper.stopping:  # drop what has not started
                    for f in [f for f in inflight if f.cancel()]:
                        del inflight[f]
                if not inflight:
                    break
                done, _ = wait(list(inflight), timeout=0.2, return_when=FIRST_COMPLETED)
                for f in done:
                    c = inflight.pop(f)
                    try:
                        result = f.result()
                    except CancelledError:
                        continue
                    except BrokenProcessPool:
                        broken = True
                        attempts[c.case_id] += 1
                        if attempts[c.case_id] >= MAX_ATTEMPTS:
                            sink.error(c, f"a worker process died {MAX_ATTEMPTS} times flying it")
                        else:
                            queue.appendleft(c)
                    except Exception as exc:  # a bug: record it, fly the others
                        sink.error(c, f"{type(exc).__name__}: {exc}")
                    else:
                        sink.result(c, result)
                if broken and not inflight:
                    break  # a fresh pool for the rest
        finally:
            if stopper.abandon:
                _terminate(ex)
            ex.shutdown(wait=not stopper.abandon, cancel_futures=True)


def run_dask(cases, address: str, sink, stopper: Stopper) -> None:
    """Fly `cases` on the Dask cluster at `address` (a running scheduler)."""
    from distributed import Client, as_completed

    client = Client(address, timeout="20s", set_as_default=False)
    try:
        by_key = {}
        futures = []
        for c in cases:
            f = client.submit(
                run_case,
                c.case_id,
                c.toml,
                c.sha256,
                c.inputs["estimator"],
                key=f"hexftc-case-{c.case_id}-{c.sha256[:12]}",
                pure=False,
            )
            by_key[f.key] = c
            futures.append(f)
        ac = as_completed(futures, loop=client.loop)
        while not ac.is_empty():
            if stopper.stopping:
                break
            batch = ac.next_batch(block=False)
            if not batch:
                time.sleep(0.05)
                continue
            for f in batch:
                c = by_key[f.key]
                if f.status == "finished":
                    sink.result(c, f.result())
                elif f.status == "error":
                    exc = f.exception()
                    sink.error(c, f"{type(exc).__name__}: {exc}")
                f.release()
        client.cancel([f for f in futures if not f.done()])
    finally:
        client.close()
