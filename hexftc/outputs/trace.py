"""Full-rate traces of a run: one row per control period, saved as `trace.npz`.

Plant-side rows (truth) and controller-side rows (estimates, commands) are recorded separately,
so the MAVLink pair can record each in its own process and the launcher merge them by time:
an outer join, so the record covers every row either process wrote, the other side's columns
NaN where it wrote none (`merge_by_time`, `row_sources`, `missing_spans`).

Keys (N rows; NED in m and m/s, body FRD in rad/s, nu = (T [N], L, M, N [N m])):
  plant:      t_s, pos_true_ned_m (N,3), vel_true_ned_m_s (N,3), quat_true_wxyz (N,4),
              euler_true_rad (N,3), omega_true_body_rad_s (N,3), lambda_true (N,R),
              rotor_speed_rad_s (N,R), nu_true (N,4), u_bar_applied (N,R), wind_ned_m_s (N,3),
              gps_error_ned_m (N,3) (GPS position error at that instant, from the sensor model)
  controller: t_s, pos_est_ned_m, vel_est_ned_m_s, pos_cmd_ned_m, pos_ref_ned_m,
              vel_ref_ned_m_s, yaw_rate_cmd_rad_s (N,), gyro_rad_s (N,3),
              omega_cmd_body_rad_s (N,3), z_des_ned (N,3), euler_est_rad (N,3), lam_hat (N,R),
              lam_hat_nss (N,R), lam_hat_no_nss (N,R) (NaN when that estimator did not run),
              nu_d (N,4), nu_alloc (N,4) (B Lambda_hat u: achieved under the estimate),
              u_bar_cmd (N,R), controller_step_us (N,)
(R: the vehicle's rotor count.)

Streamed traces (`TraceRecorder(path)`, docs/data.md): a plain NumPy `.npy` file holding a
1-D structured array, one record per row, one field per key (float64, the key's shape). It
grows by appending whole chunks of records and then rewriting the header's row count in place
(NumPy pads every .npy header for exactly this: `numpy.lib.format.GROWTH_AXIS_MAX_DIGITS`), so
at every moment the file is a valid .npy of the rows written so far: `np.load` reads it, and a
process killed (kill -9) in the middle of a chunk leaves the previous count, with the torn
chunk past it ignored. `load_trace` reads either kind into the same {key: array} dict.
"""

from __future__ import annotations

import functools
import math
import time
from itertools import chain
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

from hexftc.model import jit
from hexftc.model.rotation import quat_to_euler

_NAN3 = (math.nan,) * 3

# A chunk is started once the held rows span FLUSH_SIM_S of simulation time, or FLUSH_WALL_S
# of wall time passed since the last write, or CHUNK_ROWS rows are held (0.75 s at the 3 ms
# period); it is on disk ~20 idle points (one per key + 1) later: < 0.82 s of rows at risk.
FLUSH_SIM_S = 0.75
FLUSH_WALL_S = 0.75
CHUNK_ROWS = 250
HARD_CAP_CHUNKS = 8  # append writes synchronously past CHUNK_ROWS * this (no tick called)


def _column(values: tuple, shape: tuple, key: str) -> np.ndarray:
    """One key's values of n rows -> float64 (n, *shape); the values as np.asarray gives them
    (fromiter for the common flat cases: 2x faster, same doubles)."""
    n = len(values)
    try:
        if not shape:
            return np.fromiter(values, float, count=n)
        if len(shape) == 1 and set(map(len, values)) == {shape[0]}:
            k = shape[0]
            return np.fromiter(chain.from_iterable(values), float, count=n * k).reshape(n, k)
    except (TypeError, ValueError):
        pass  # None (-> NaN), odd types: numpy's general conversion below
    try:
        a = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"trace key {key!r}: rows of different shapes or types ({exc})") from None
    if a.shape[1:] != tuple(shape):
        raise ValueError(f"trace key {key!r}: shape {a.shape[1:]}, first row had {shape}")
    return a


class TraceRecorder:
    """Append rows (dicts of scalars / short sequences, the same keys in the same order every
    row) fast: one tuple of the row's values per row.

    Without `path`, rows stay in memory until `arrays()` stacks them per key (library use, short
    runs). With `path`, the rows are streamed to that file (the module docstring's format) and
    memory stays bounded: `tick()`, called at the loop's idle point, starts a chunk when the
    held rows span FLUSH_SIM_S of `t_s`, CHUNK_ROWS rows or FLUSH_WALL_S of wall time, then
    converts one key per call (~35 us each for 250 rows) and writes the chunk on the call after
    the last key; `flush()` writes everything held now (close path, stalled loops); `close()`
    flushes and closes the file. `append` itself only stores the tuple (and writes
    synchronously if nobody ticks for HARD_CAP_CHUNKS chunks).
    """

    def __init__(self, path=None, *, chunk_rows: int = CHUNK_ROWS) -> None:
        self._keys: tuple[str, ...] | None = None
        self._rows: list[tuple] = []
        self.path = None if path is None else Path(path)
        self._chunk_rows = int(chunk_rows)
        self._cap = self._chunk_rows * HARD_CAP_CHUNKS if path is not None else -1
        self._shapes: tuple[tuple, ...] = ()
        self._t_index: int | None = None
        self._dtype: np.dtype | None = None
        self._fh = None
        self._header_len = 0
        self.rows_written = 0
        self.chunks_written = 0
        self._conv: list | None = None  # [chunk array, columns, next key index]
        self._last_write_wall = time.monotonic()

    def append(self, row: dict) -> None:
        keys = tuple(row)
        if keys != self._keys:
            if self._keys is not None:
                raise ValueError(f"trace row keys {keys} differ from the first row's {self._keys}")
            self._first_row(row)
        self._rows.append(tuple(row.values()))
        if len(self._rows) == self._cap:
            self.flush()

    def _first_row(self, row: dict) -> None:
        self._keys = tuple(row)
        self._shapes = tuple(np.shape(v) for v in row.values())
        self._t_index = self._keys.index("t_s") if "t_s" in self._keys else None
        fields = zip(self._keys, self._shapes, strict=True)
        self._dtype = np.dtype([(k, "<f8", s) for k, s in fields])

    def __len__(self) -> int:
        converting = len(self._conv[0]) if self._conv is not None else 0
        return self.rows_written + converting + len(self._rows)

    @property
    def held_rows(self) -> int:
        """Rows held in memory now (pending + the chunk being converted)."""
        return len(self) - self.rows_written

    # ------------------------------------------------------------ streaming

    def tick(self) -> None:
        """The idle-point slice: at most one key's conversion or one chunk write."""
        if self.path is None:
            return
        conv = self._conv
        if conv is not None:
            chunk, cols, i = conv
            if i < len(cols):
                chunk[self._keys[i]] = _column(cols[i], self._shapes[i], self._keys[i])
                conv[2] = i + 1
            else:
                self._conv = None
                self._write(chunk)
            return
        rows = self._rows
        if not rows:
            return
        ti = self._t_index
        if (
            len(rows) >= self._chunk_rows
            or (ti is not None and rows[-1][ti] - rows[0][ti] >= FLUSH_SIM_S)
            or time.monotonic() - self._last_write_wall >= FLUSH_WALL_S
        ):
            self._rows = []
            self._conv = [np.empty(len(rows), self._dtype), list(zip(*rows, strict=True)), 0]

    def flush(self) -> None:
        """Write every held row now (the chunk in conversion first)."""
        if self.path is None:
            return
        while self._conv is not None:
            self.tick()
        if self._rows:
            rows, self._rows = self._rows, []
            self._write(self._stack(rows))

    def close(self) -> None:
        """Flush and close the file (the recorder stays readable through `arrays()`)."""
        if self.path is None:
            return
        try:
            self.flush()
        finally:
            if self._fh is not None and not self._fh.closed:
                self._fh.close()

    def _stack(self, rows: list[tuple]) -> np.ndarray:
        out = np.empty(len(rows), self._dtype)
        for k, s, c in zip(self._keys, self._shapes, zip(*rows, strict=True), strict=True):
            out[k] = _column(c, s, k)
        return out

    def _header(self, n: int) -> None:
        """The .npy header for n rows at offset 0 (same length for any n < 10**21)."""
        d = {"descr": npy_format.dtype_to_descr(self._dtype), "fortran_order": False, "shape": (n,)}
        self._fh.seek(0)
        npy_format.write_array_header_1_0(self._fh, d)
        if self._fh.tell() != self._header_len:  # the padding NumPy reserves ran out (never)
            raise RuntimeError(f"{self.path}: .npy header changed length at {n} rows")

    def _write(self, chunk: np.ndarray) -> None:
        """Append `chunk`, then the new row count: a kill between the two leaves the old count."""
        if self._fh is None:
            self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
            d = {"descr": npy_format.dtype_to_descr(self._dtype), "fortran_order": False}
            npy_format.write_array_header_1_0(self._fh, {**d, "shape": (0,)})
            self._header_len = self._fh.tell()
        fh = self._fh
        fh.seek(0, 2)
        fh.write(memoryview(chunk).cast("B"))
        fh.flush()
        self.rows_written += len(chunk)
        self.chunks_written += 1
        self._header(self.rows_written)
        fh.flush()
        self._last_write_wall = time.monotonic()

    # ------------------------------------------------------------ reading

    def arrays(self) -> dict[str, np.ndarray]:
        """{key: array (N,) or (N, k)}, float64 (a streamed recorder flushes, then reads its
        file back)."""
        if self._keys is None:
            return {}
        if self.path is None:
            return self._columns(self._rows)
        self.flush()
        if self._fh is not None and not self._fh.closed:
            self._fh.flush()
        return load_trace(self.path)

    def _columns(self, rows: list[tuple]) -> dict[str, np.ndarray]:
        cols = zip(*rows, strict=True)
        return {k: _column(c, s, k) for k, s, c in zip(self._keys, self._shapes, cols, strict=True)}


def _tup(x) -> tuple | list:
    """A short vector as a tuple (numpy arrays through tolist: Python floats, same values)."""
    return x.tolist() if type(x) is np.ndarray else tuple(x)


def plant_row(plant, t_s: float, u_bar_applied, sensors=None) -> dict:
    """Truth at t_s; with `sensors` (a `SensorSuite`) also the GPS error it had then.

    A `sitl.plant.Plant` is read through `trace_tuple()` (no arrays; fields by name from its
    `trace_layout`, `hexftc.model.vehicle.truth_layout`); any other plant through `state`,
    `effectiveness`, `nu_true`, `wind_ned_m_s`. Same values either way.
    """
    trace_tuple = getattr(plant, "trace_tuple", None)
    if trace_tuple is not None:
        v = trace_tuple()
        S = _slices(plant.trace_layout)
        q = v[S["q"]]
        row = {
            "t_s": t_s,
            "pos_true_ned_m": v[S["p"]],
            "vel_true_ned_m_s": v[S["v"]],
            "quat_true_wxyz": q,
            "euler_true_rad": quat_to_euler(q),
            "omega_true_body_rad_s": v[S["w"]],
            "lambda_true": v[S["lam"]],
            "rotor_speed_rad_s": v[S["rotor"]],
            "nu_true": v[S["nu"]],
            "u_bar_applied": _tup(u_bar_applied),
            "wind_ned_m_s": v[S["wind"]],
        }
    else:
        s = plant.state
        q = tuple(s.quaternion_wxyz)
        row = {
            "t_s": t_s,
            "pos_true_ned_m": tuple(s.position_ned_m),
            "vel_true_ned_m_s": tuple(s.velocity_ned_m_s),
            "quat_true_wxyz": q,
            "euler_true_rad": quat_to_euler(q),
            "omega_true_body_rad_s": tuple(s.omega_body_rad_s),
            "lambda_true": tuple(plant.effectiveness),
            "rotor_speed_rad_s": tuple(s.rotor_speed_rad_s),
            "nu_true": tuple(plant.nu_true),
            "u_bar_applied": tuple(u_bar_applied),
            "wind_ned_m_s": tuple(plant.wind_ned_m_s),
        }
    if sensors is not None:
        row["gps_error_ned_m"] = tuple(sensors.gps_error_ned_m)
    return row


@functools.cache
def _slices(lay) -> dict:
    """{field: slice} of a trace layout (cached: one dict per rotor count)."""
    return jit.slices(lay)


def controller_row(ctrl, t_s: float) -> dict:
    pos = ctrl.position
    att = ctrl.attitude
    lists = getattr(ctrl, "trace_lists", None)  # the controller's values without arrays
    if lists is not None:
        lam, u_bar, nu_alloc = lists()
    else:
        lam, u_bar, nu_alloc = _tup(ctrl.lam_hat), _tup(ctrl.u_bar), _tup(ctrl.nu_alloc)
    shadow = _tup(ctrl.shadow.lam_hat) if ctrl.shadow is not None else (math.nan,) * len(lam)
    R = ctrl.R_IB
    started = ctrl.position_started
    x_c = ctrl.x_c if ctrl.x_c is not None else _NAN3
    x_d = tuple(pos.x_d) if started else _NAN3
    v_d = tuple(pos.v_d) if started else _NAN3
    return {
        "t_s": t_s,
        "pos_est_ned_m": tuple(ctrl.nav.position_ned_m),
        "vel_est_ned_m_s": tuple(ctrl.nav.velocity_ned_m_s),
        "pos_cmd_ned_m": tuple(x_c),
        "pos_ref_ned_m": x_d,
        "vel_ref_ned_m_s": v_d,
        "yaw_rate_cmd_rad_s": ctrl.omega_z_c,
        "gyro_rad_s": tuple(ctrl.gyro),
        "omega_cmd_body_rad_s": tuple(att.omega_d),
        "z_des_ned": tuple(att.z_d),
        "euler_est_rad": (
            math.atan2(R[7], R[8]),
            math.asin(max(-1.0, min(1.0, -R[6]))),
            math.atan2(R[3], R[0]),
        ),
        "lam_hat": lam,
        "lam_hat_nss": lam if ctrl.cfg.nss else shadow,
        "lam_hat_no_nss": shadow if ctrl.cfg.nss else lam,
        "nu_d": _tup(ctrl.nu_d),
        "nu_alloc": nu_alloc,
        "u_bar_cmd": u_bar,
        "controller_step_us": ctrl.step_time_us,
    }


PLANT_MARK, CONTROLLER_MARK = "u_bar_applied", "u_bar_cmd"  # finite in every row of their side
MIN_GAP_S = 0.1  # `missing_spans`: shorter runs of missing rows (a skipped sample) are not listed


def _us(t) -> np.ndarray:
    return np.round(np.asarray(t, dtype=float) * 1e6).astype(np.int64)


def _outer_join(t_plant, t_controllers) -> tuple[np.ndarray, tuple, list[tuple]]:
    """(every instant of either side in us, sorted; (plant rows, their positions); per controller
    part (its rows, their positions)). The first row of an instant counts (in a part, and across
    controller parts the earlier part: a restarted companion never overlaps the dead one)."""
    tp, pfirst = np.unique(_us(t_plant), return_index=True)
    tcs = [_us(t) for t in t_controllers]
    allc = np.concatenate(tcs) if tcs else np.zeros(0, np.int64)
    part = np.concatenate([np.full(len(t), j) for j, t in enumerate(tcs)]) if tcs else allc
    row = np.concatenate([np.arange(len(t)) for t in tcs]) if tcs else allc
    tc, cfirst = np.unique(allc, return_index=True)
    common = np.union1d(tp, tc)
    pos_p, pos_c = np.searchsorted(common, tp), np.searchsorted(common, tc)
    parts = [(row[cfirst][part[cfirst] == j], pos_c[part[cfirst] == j]) for j in range(len(tcs))]
    return common, (pfirst, pos_p), parts


def _scatter(out: dict, n: int, arrays: dict, rows, pos) -> None:
    """out[k][pos] = arrays[k][rows] for every key but t_s; NaN where a key has no row."""
    for k, v in arrays.items():
        if k == "t_s":
            continue
        if k not in out:
            out[k] = np.full((n, *v.shape[1:]), np.nan)
        out[k][pos] = v[rows]


def merge_by_time(plant: dict, controller) -> dict:
    """Outer join of the plant's arrays and the controller's (a dict, or several: the parts of
    a restarted companion) on t_s: one row per instant either side wrote, the other side's
    columns NaN where it wrote none (the plant flying on after the companion's death, rows the
    plant lost when it was killed, a real-time sample the companion skipped)."""
    parts = [controller] if isinstance(controller, dict) else list(controller)
    common, (rp, pp), cparts = _outer_join(plant["t_s"], [c["t_s"] for c in parts])
    out = {"t_s": common * 1e-6}
    _scatter(out, len(common), plant, rp, pp)
    for c, (rc, pc) in zip(parts, cparts, strict=True):
        _scatter(out, len(common), c, rc, pc)
    return out


def merge_files(plant_path, controller_path) -> dict:
    """`merge_by_time` of trace files (streamed or .npz; `controller_path` one path or several),
    the same dict; each part read once, only its joined rows: memory ~ the result + one part."""
    paths = [controller_path] if isinstance(controller_path, str | Path) else controller_path
    t_c = [load_trace(p, keys=("t_s",))["t_s"] for p in paths]
    common, (rp, pp), cparts = _outer_join(load_trace(plant_path, keys=("t_s",))["t_s"], t_c)
    out = {"t_s": common * 1e-6}
    _scatter(out, len(common), load_trace(plant_path, rows=rp), slice(None), pp)
    for path, (rc, pc) in zip(paths, cparts, strict=True):
        _scatter(out, len(common), load_trace(path, rows=rc), slice(None), pc)
    return out


def row_sources(tr: dict) -> tuple[np.ndarray, np.ndarray]:
    """(plant wrote this row, controller wrote this row): (N,) bools of a (merged) trace, from
    the columns each side always fills (`PLANT_MARK`, `CONTROLLER_MARK`); all True for a side
    whose mark is not in the trace (a trace of `hexftc sim` has both everywhere)."""
    n = len(tr["t_s"])
    out = []
    for key in (PLANT_MARK, CONTROLLER_MARK):
        v = tr.get(key)
        ok = np.ones(n, bool) if v is None else np.isfinite(np.asarray(v, float).reshape(n, -1))
        out.append(ok if ok.ndim == 1 else np.all(ok, axis=1))
    return out[0], out[1]


def missing_spans(t, ok, min_s: float = MIN_GAP_S) -> list[tuple[float, float]]:
    """[(t of the first, t of the last row)] of each run of rows with `ok` False lasting at
    least min_s (t (N,) s, ok (N,) bool)."""
    t, bad = np.asarray(t, dtype=float), ~np.asarray(ok, bool)
    if not np.any(bad):
        return []
    d = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends, strict=True)
            if t[b] - t[a] >= min_s - 1e-9]  # fmt: skip


def save_trace(path, arrays: dict) -> None:
    """`arrays` as a compressed .npz at `path`, atomically (a reader sees the old file or the
    new one, never a part)."""
    from hexftc.outputs.files import savez_atomic

    savez_atomic(path, arrays)


READ_BLOCK_ROWS = 1 << 15  # records per read of a streamed trace (~16 MB of 500-byte rows)


def load_trace(path, keys=None, rows=None) -> dict[str, np.ndarray]:
    """{key: array} of a trace.npz or of a streamed trace (.npy of records, complete or cut by
    a kill: the rows up to its last header update). `keys`: only these; `rows`: only these row
    indices (any order). A streamed trace is read in blocks of READ_BLOCK_ROWS records (never
    mapped), so memory is the result plus one block."""
    with open(path, "rb") as fh:
        if fh.read(6) != npy_format.MAGIC_PREFIX:
            with np.load(path, allow_pickle=False) as z:
                names = z.files if keys is None else list(keys)
                return {k: z[k] if rows is None else z[k][rows] for k in names}
        fh.seek(0)
        major, _ = npy_format.read_magic(fh)
        header = (
            npy_format.read_array_header_1_0 if major == 1 else npy_format.read_array_header_2_0
        )
        shape, _, dtype = header(fh)
        if dtype.names is None or len(shape) != 1:
            raise ValueError(f"{path}: not a streamed trace (want a 1-D array of records)")
        return _read_records(fh, path, dtype, shape[0], keys, rows)


def _read_records(fh, path, dtype, n: int, keys, rows) -> dict[str, np.ndarray]:
    names = dtype.names if keys is None else tuple(keys)
    if rows is None:
        sel, order = None, None
        m = n
    else:
        rows = np.asarray(rows, dtype=np.int64)
        order = np.argsort(rows, kind="stable")
        sel = rows[order]
        if sel.size and (sel[0] < 0 or sel[-1] >= n):
            raise IndexError(f"{path}: rows outside 0..{n - 1}")
        m = sel.size
    out = {k: np.empty((m, *dtype[k].shape)) for k in names}
    buf = np.empty(min(n, READ_BLOCK_ROWS), dtype)
    pos = 0
    for start in range(0, n, READ_BLOCK_ROWS):
        count = min(READ_BLOCK_ROWS, n - start)
        block = buf[:count]
        if fh.readinto(block.view(np.uint8)) != block.nbytes:
            raise ValueError(f"{path}: shorter than the {n} rows its header counts")
        if sel is None:
            for k in names:
                out[k][start : start + count] = block[k]
            continue
        end = int(np.searchsorted(sel, start + count, side="left"))
        idx = sel[pos:end] - start
        for k in names:
            out[k][pos:end] = block[k][idx]
        pos = end
    if order is not None and np.any(order[1:] < order[:-1]):  # back to the asked order
        for k in names:
            v = np.empty_like(out[k])
            v[order] = out[k]
            out[k] = v
    return out
