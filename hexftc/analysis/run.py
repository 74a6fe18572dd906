"""A run as the outputs see it: trace arrays, summary, vehicle and the fault timeline.

`load_run(DIR)` is the one reader of a run directory (trace.npz + summary.json) for the figures
and the report, which both work from the `Run` it returns.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hexftc.model.config import ConfigError, validate
from hexftc.model.vehicle import Vehicle
from hexftc.outputs.trace import load_trace, missing_spans, row_sources

LINK_EVENT_PREFIXES = ("failsafe_", "companion_", "lockstep_")  # the plant's link supervisor
PINV_SUBSAMPLE = 10  # offline pinv allocation on every 10th trace row (Fig. 10/11, report)
SAT_TOL = 1e-3  # u_bar within this of 0 or 1 counts as saturated


@dataclass
class Phase:
    """A contiguous span with the same lambda_true: t0_s..t1_s, kind in nominal/degraded/failed."""

    t0_s: float
    t1_s: float
    kind: str
    lam: tuple


@dataclass
class Event:
    """A change of lambda_true at t_s: rotor (1-based) goes to effectiveness."""

    t_s: float
    rotor: int
    effectiveness: float


def _held(lambda_true) -> np.ndarray:
    """lambda_true with rows the plant did not write (NaN in a merged trace) holding the value
    of the row before (the first written row for leading ones): no change is invented there."""
    lt = np.array(lambda_true, dtype=float)
    ok = np.all(np.isfinite(lt), axis=1)
    if ok.all() or not ok.any():
        return lt if ok.all() else np.ones_like(lt)
    idx = np.maximum.accumulate(np.where(ok, np.arange(len(lt)), 0))
    idx[: int(np.argmax(ok))] = int(np.argmax(ok))
    return lt[idx]


def fault_events(t, lambda_true) -> list[Event]:
    """Every change of one rotor's lambda_true, from the trace (t (T,) s, lambda_true (T, N))."""
    lt = _held(lambda_true)
    out = []
    for k in np.nonzero(np.any(np.diff(lt, axis=0) != 0, axis=1))[0] + 1:
        for i in np.nonzero(lt[k] != lt[k - 1])[0]:
            out.append(Event(float(t[k]), int(i) + 1, float(lt[k, i])))
    return out


def fault_phases(t, lambda_true) -> list[Phase]:
    """Spans of constant lambda_true; kind 'failed' if any lambda is 0, 'degraded' if any < 1."""
    lt = _held(lambda_true)
    t = np.asarray(t)
    cuts = [0, *(np.nonzero(np.any(np.diff(lt, axis=0) != 0, axis=1))[0] + 1), len(t)]
    out = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        lam = lt[a]
        kind = "failed" if np.any(lam <= 0.0) else "degraded" if np.any(lam < 1.0) else "nominal"
        t1 = float(t[b]) if b < len(t) else float(t[-1])
        out.append(Phase(float(t[a]), t1, kind, tuple(float(x) for x in lam)))
    return out


@dataclass
class Run:
    """A loaded run: trace arrays, summary dict, vehicle and the derived fault timeline."""

    out_dir: Path
    tr: dict
    summary: dict
    vehicle: Vehicle
    events: list = field(default_factory=list)
    phases: list = field(default_factory=list)
    rotor: int = 3  # the faulted rotor (1-based) whose lambda is overlaid
    # Spans (t0_s, t1_s) with no controller row: the plant flew alone (its link-loss fallback
    # after the companion died); and the link failsafe's events (summary "failsafes").
    no_controller: list = field(default_factory=list)
    link_events: list = field(default_factory=list)
    _pinv: tuple | None = None

    @property
    def t(self) -> np.ndarray:
        return self.tr["t_s"]

    def pinv(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Offline pinv allocation on every PINV_SUBSAMPLE-th row: (idx, u_bar (n,N), nu (n,4))."""
        if self._pinv is None:
            from hexftc.control.allocation import make_allocator

            alloc = make_allocator("pinv", self.vehicle)
            nu_d, lam = self.tr["nu_d"], self.tr["lam_hat"]
            idx = np.arange(0, len(self.t), PINV_SUBSAMPLE)
            idx = idx[
                np.all(np.isfinite(nu_d[idx]), axis=1) & np.all(np.isfinite(lam[idx]), axis=1)
            ]
            u = np.empty((len(idx), self.vehicle.n_rotors))
            nu = np.empty((len(idx), 4))
            for j, k in enumerate(idx):
                u[j] = alloc.allocate(nu_d[k], lam[k])
                nu[j] = alloc.nu_achieved(u[j], lam[k])
            self._pinv = (idx, u, nu)
        return self._pinv


def load_run(out_dir, vehicle: Vehicle | None = None) -> Run:
    """Load DIR/trace.npz and DIR/summary.json; ValueError naming a missing file or key."""
    d = Path(out_dir)
    for name in ("trace.npz", "summary.json"):
        if not (d / name).is_file():
            raise ValueError(f"run directory {str(d)!r} has no {name}")
    try:
        tr = load_trace(d / "trace.npz")
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:  # truncated, not npz
        raise ValueError(f"{d / 'trace.npz'}: not a readable trace ({exc})") from None
    need = ("t_s", "lambda_true", "lam_hat", "nu_d", "u_bar_cmd", "pos_true_ned_m")
    for k in need:
        if k not in tr:
            raise ValueError(f"{d / 'trace.npz'}: key {k!r} missing")
    if len(tr["t_s"]) < 2:
        raise ValueError(f"{d / 'trace.npz'}: t_s has {len(tr['t_s'])} rows, need >= 2")
    try:
        summary = json.loads((d / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # JSONDecodeError, UnicodeDecodeError
        raise ValueError(f"{d / 'summary.json'}: not readable JSON ({exc})") from None
    if not isinstance(summary, dict):
        raise ValueError(f"{d / 'summary.json'}: not a JSON object")
    if "pos_ref_ned_m" in tr:  # the navigation filter reports zeros until it is initialised
        started = np.all(np.isfinite(tr["pos_ref_ned_m"]), axis=1)
        k0 = int(np.argmax(started)) if np.any(started) else len(started)
        for key in ("pos_est_ned_m", "vel_est_ned_m_s"):
            if key in tr and k0 > 0:
                tr[key] = np.array(tr[key], dtype=float)
                tr[key][:k0] = np.nan
    if vehicle is None:
        vehicle = run_vehicle(summary)
    n = np.shape(tr["lambda_true"])[1] if np.ndim(tr["lambda_true"]) == 2 else None
    if n is not None and n != vehicle.n_rotors:
        raise ValueError(
            f"{d / 'trace.npz'}: {n} rotors in the trace, {vehicle.n_rotors} in the vehicle"
        )
    run = Run(d, tr, summary, vehicle)
    run.events = fault_events(tr["t_s"], tr["lambda_true"])
    run.phases = fault_phases(tr["t_s"], tr["lambda_true"])
    run.no_controller = missing_spans(tr["t_s"], row_sources(tr)[1])
    run.link_events = [
        e for e in summary.get("failsafes") or () if isinstance(e, dict)
        and str(e.get("kind", "")).startswith(LINK_EVENT_PREFIXES)
        and isinstance(e.get("t_s"), int | float)
    ]  # fmt: skip
    lt = _held(tr["lambda_true"])
    if np.any(lt < 1.0):
        run.rotor = int(np.argmin(np.min(lt, axis=0))) + 1
    return run


def run_vehicle(summary: dict) -> Vehicle:
    """The vehicle a run flew: the resolved scenario's in its summary's provenance (every
    field, the rotors included), else the default (a summary from before airframes)."""
    data = ((summary.get("provenance") or {}).get("scenario") or {}).get("vehicle")
    if not isinstance(data, dict):
        return Vehicle()
    try:
        return validate(Vehicle, data)
    except ConfigError:
        return Vehicle()


def lam_hat_of_interest(run: Run) -> tuple[float, np.ndarray]:
    """(t_s, lam_hat): at the end of the most severe fault phase, or the final one if no fault;
    the last row at or before it with a finite lam_hat (a merged pair trace has plant-only rows,
    NaN in the companion's columns, e.g. after its last answer in real time)."""
    severe = [p for p in run.phases if p.kind != "nominal"]
    if severe:
        p = min(severe, key=lambda p: (min(p.lam), -(p.t1_s - p.t0_s)))
        k = max(0, int(np.searchsorted(run.t, p.t1_s)) - 1)
    else:
        k = len(run.t) - 1
    lam = np.asarray(run.tr["lam_hat"], dtype=float)
    ok = np.flatnonzero(np.all(np.isfinite(lam[: k + 1]), axis=1))  # merged rows may lack it
    if len(ok) == 0:  # no companion row at all (a partial run): the nominal set
        return float(run.t[k]), np.ones(lam.shape[1] if lam.ndim == 2 else run.vehicle.n_rotors)
    return float(run.t[ok[-1]]), lam[ok[-1]]
