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
import itertools
import math
import time
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

from hexftc.model.rotation import quat_to_euler

_NAN3 = (math.nan,) * 3
_NAN6 = (math.nan,) * 6

# A chunk is written once the held rows span FLUSH_SIM_S of simulation time, or FLUSH_WALL_S
# of wall time passed since the last write, or CHUNK_ROWS rows are held (0.75 s at the 3 ms
# period), at the next idle point (`tick`): < 0.76 s of rows at risk.
FLUSH_SIM_S = 0.75
FLUSH_WALL_S = 0.75
CHUNK_ROWS = 250
HARD_CAP_CHUNKS = 8  # rows are written synchronously past CHUNK_ROWS * this (no tick called)
BLOCK_ROWS = 1024  # rows per float64 block at most (a large chunk_rows allocates as rows come)


class RowLayout:
    """A flat trace row: its keys in order and each key's shape; a row is `width` numbers, each
    key's values following the previous key's (row-major for shapes of more than one axis)."""

    def __init__(self, fields) -> None:
        self.keys = tuple(str(k) for k, _ in fields)
        self.shapes = tuple(tuple(int(n) for n in s) for _, s in fields)
        if len(set(self.keys)) != len(self.keys):
            raise ValueError(f"trace layout: repeated keys in {self.keys}")
        sizes = [math.prod(s) for s in self.shapes]
        self.offsets = (0, *itertools.accumulate(sizes))  # key i: offsets[i] .. offsets[i + 1]
        self.width = self.offsets[-1]
        self.dtype = np.dtype([(k, "<f8", s) for k, s in zip(self.keys, self.shapes, strict=True)])
        self.t_index = self.offsets[self.keys.index("t_s")] if "t_s" in self.keys else None

    @classmethod
    def of_row(cls, row: dict) -> RowLayout:
        """The layout of a dict row (each value's numpy shape)."""
        return cls([(k, np.shape(v)) for k, v in row.items()])

    def block(self, values, n: int) -> np.ndarray:
        """n rows of flat values (a sequence of n * width numbers; None -> NaN) -> (n, width)."""
        try:
            a = np.array(values, dtype=float)
        except (TypeError, ValueError) as exc:
            msg = f"trace rows of keys {self.keys}: values not numbers ({exc})"
            raise ValueError(msg) from None
        return a.reshape(n, self.width)

    def records(self, block: np.ndarray) -> np.ndarray:
        """(n, width) float64 -> the (n,) structured records of `dtype` (a view, no copy)."""
        return np.ascontiguousarray(block).view(self.dtype).reshape(len(block))

    def columns(self, block: np.ndarray) -> dict[str, np.ndarray]:
        """(n, width) -> {key: (n, *shape)} (contiguous copies)."""
        n, o = len(block), self.offsets
        return {k: block[:, o[i] : o[i + 1]].reshape(n, *s).copy()
                for i, (k, s) in enumerate(zip(self.keys, self.shapes, strict=True))}  # fmt: skip

    def as_dict(self, values) -> dict:
        """One flat row as {key: float, or tuple of floats}."""
        o = self.offsets
        return {k: (values[o[i]] if not s else tuple(values[o[i] : o[i + 1]]))
                for i, (k, s) in enumerate(zip(self.keys, self.shapes, strict=True))}  # fmt: skip

    def flatten(self, row: dict) -> list:
        """A dict row of this layout's keys -> its flat values (a clear error on any other)."""
        if tuple(row) != self.keys:
            raise ValueError(f"trace row keys {tuple(row)} differ from the first row's {self.keys}")
        out: list = []
        for k, s, v in zip(self.keys, self.shapes, row.values(), strict=True):
            if not s:
                out.append(v)
                continue
            try:
                flat = np.ravel(v).tolist() if len(s) > 1 else list(v)
            except TypeError:
                flat = None
            if flat is None or len(flat) != math.prod(s):
                raise ValueError(f"trace key {k!r}: value {v!r}, first row had shape {s}")
            out += flat
        return out


class TraceRecorder:
    """Append rows fast: a dict per row (keys and shapes from the first row, the same in every
    row), or with `layout` flat values (`append_values`: one sequence of `layout.width` numbers
    per row, no dict), or the row itself (`next_row`: a float64 row to fill in place, e.g. by a
    compiled writer, `plant_writer` / `controller_writer`). Held rows are preallocated float64
    blocks (of chunk_rows rows, at most BLOCK_ROWS): no Python number per value, no conversion
    later.

    Without `path`, the blocks are kept in memory until `arrays()` returns them per key. With
    `path`, the rows are streamed to that file (the module docstring's format) and memory stays
    bounded: `tick()`, called at the loop's idle point, writes the held rows as one chunk when
    they span FLUSH_SIM_S of `t_s`, CHUNK_ROWS rows or FLUSH_WALL_S of wall time; `flush()`
    writes everything held now (close path, stalled loops); `close()` flushes and closes the
    file. Appending only stores the values (and writes synchronously if nobody ticks for
    HARD_CAP_CHUNKS chunks).
    """

    def __init__(self, path=None, *, chunk_rows: int = CHUNK_ROWS, layout=None) -> None:
        self.layout: RowLayout | None = layout
        self._blocks: list[np.ndarray] = []  # full (block rows, width) blocks held
        self._block: np.ndarray | None = None  # the block being filled: rows 0 .. _n - 1
        self._n = 0
        self._held = 0  # rows held: in _blocks and _block
        self.path = None if path is None else Path(path)
        self._chunk_rows = max(1, int(chunk_rows))
        self._block_rows = min(self._chunk_rows, BLOCK_ROWS)
        self._cap = self._chunk_rows * HARD_CAP_CHUNKS if path is not None else -1
        self._fh = None
        self._header_len = 0
        self.rows_written = 0
        self.chunks_written = 0
        self._last_write_wall = time.monotonic()

    def next_row(self) -> np.ndarray:
        """Append one row and return it: a writable (layout.width,) float64 view, NaN until
        written. Fill it before the next call of any other method (tick may write it)."""
        if self._held == self._cap:  # nobody ticks: write before handing out another row
            self.flush()
        b, n = self._block, self._n
        if b is None or n == len(b):
            if b is not None:
                self._blocks.append(b)
            if self.layout is None:
                raise ValueError("TraceRecorder.next_row needs a layout")
            b = self._block = np.full((self._block_rows, self.layout.width), math.nan)
            n = 0
        self._n = n + 1
        self._held += 1
        return b[n]

    def append(self, row: dict) -> None:
        """One dict row (the first row's keys, in its order, with its shapes)."""
        if self.layout is None:
            self.layout = RowLayout.of_row(row)
        self._put(self.layout.flatten(row))

    def append_values(self, values) -> None:
        """One flat row of `layout.width` numbers (`RowLayout`; None -> NaN)."""
        lay = self.layout
        if lay is None:
            raise ValueError("TraceRecorder.append_values needs a layout")
        if len(values) != lay.width:
            raise ValueError(f"trace row of {len(values)} values, the layout has {lay.width}")
        self._put(values)

    def _put(self, values) -> None:
        row = self.next_row()
        try:
            row[:] = values
        except (TypeError, ValueError) as exc:  # not appended after all
            self._n -= 1
            self._held -= 1
            row[:] = math.nan
            msg = f"trace rows of keys {self.layout.keys}: values not numbers ({exc})"
            raise ValueError(msg) from None

    def _take(self) -> np.ndarray:
        """The held rows as one (n, width) block (a view when they are in one block); nothing
        held afterwards."""
        if self.layout is None:
            return np.zeros((0, 0))
        parts = self._blocks
        if self._block is not None:
            parts = [*parts, self._block[: self._n]]
        self._blocks, self._block, self._n, self._held = [], None, 0, 0
        if not parts:
            return np.zeros((0, self.layout.width))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def __len__(self) -> int:
        return self.rows_written + self._held

    @property
    def held_rows(self) -> int:
        """Rows held in memory now (not written to the file yet)."""
        return self._held

    # ------------------------------------------------------------ streaming

    def tick(self) -> None:
        """The idle point: the held rows written as one chunk once one is due."""
        if self.path is None or not self._held:
            return
        ti = self.layout.t_index
        if (
            self._held >= self._chunk_rows
            or (ti is not None and self._last_t() - self._first_t() >= FLUSH_SIM_S)
            or time.monotonic() - self._last_write_wall >= FLUSH_WALL_S
        ):
            self._write(self.layout.records(self._take()))

    def _first_t(self) -> float:
        b = self._blocks[0] if self._blocks else self._block
        return b[0, self.layout.t_index]

    def _last_t(self) -> float:
        return self._block[self._n - 1, self.layout.t_index]

    def flush(self) -> None:
        """Write every held row now."""
        if self.path is None:
            return
        if self._held:
            self._write(self.layout.records(self._take()))

    def close(self) -> None:
        """Flush and close the file (the recorder stays readable through `arrays()`)."""
        if self.path is None:
            return
        try:
            self.flush()
        finally:
            if self._fh is not None and not self._fh.closed:
                self._fh.close()

    def _header(self, n: int) -> None:
        """The .npy header for n rows at offset 0 (same length for any n < 10**21)."""
        d = {"descr": npy_format.dtype_to_descr(self.layout.dtype), "fortran_order": False,
             "shape": (n,)}  # fmt: skip
        self._fh.seek(0)
        npy_format.write_array_header_1_0(self._fh, d)
        if self._fh.tell() != self._header_len:  # the padding NumPy reserves ran out (never)
            raise RuntimeError(f"{self.path}: .npy header changed length at {n} rows")

    def _write(self, chunk: np.ndarray) -> None:
        """Append `chunk`, then the new row count: a kill between the two leaves the old count."""
        if self._fh is None:
            self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
            d = {"descr": npy_format.dtype_to_descr(self.layout.dtype), "fortran_order": False}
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
        if self.layout is None:
            return {}
        if self.path is None:
            block = self._take()
            self._blocks, self._block, self._n = [], block, len(block)  # kept, appendable
            self._held = len(block)
            return self.layout.columns(block)
        self.flush()
        if self._fh is not None and not self._fh.closed:
            self._fh.flush()
        return load_trace(self.path)


def _tup(x) -> tuple | list:
    """A short vector as a tuple (numpy arrays through tolist: Python floats, same values)."""
    return x.tolist() if type(x) is np.ndarray else tuple(x)


@functools.cache
def plant_layout(n_rotors: int, gps_error: bool = True) -> RowLayout:
    """The plant's trace row (`plant_values`; module docstring: keys and units)."""
    n = int(n_rotors)
    return RowLayout([
        ("t_s", ()), ("pos_true_ned_m", (3,)), ("vel_true_ned_m_s", (3,)),
        ("quat_true_wxyz", (4,)), ("euler_true_rad", (3,)), ("omega_true_body_rad_s", (3,)),
        ("lambda_true", (n,)), ("rotor_speed_rad_s", (n,)), ("nu_true", (4,)),
        ("u_bar_applied", (n,)), ("wind_ned_m_s", (3,)),
        *([("gps_error_ned_m", (3,))] if gps_error else []),
    ])  # fmt: skip


def plant_values(plant, t_s: float, u_bar_applied, sensors=None) -> list:
    """The flat row of `plant_layout(N, sensors is not None)`: truth at t_s; with `sensors` (a
    `SensorSuite`) also the GPS error it had then.

    A `sitl.plant.Plant` is read through `trace_tuple()` (no arrays; its `trace_layout`,
    `hexftc.model.vehicle.truth_layout`: p v q w lam rotor nu wind); any other plant through
    `state`, `effectiveness`, `nu_true`, `wind_ned_m_s`. Same values either way.
    """
    trace_tuple = getattr(plant, "trace_tuple", None)
    if trace_tuple is not None:
        v = trace_tuple()
        L = plant.trace_layout
        q = v[L.q : L.w]
        row = [t_s, *v[: L.w], *quat_to_euler(q), *v[L.w : L.wind], *u_bar_applied,
               *v[L.wind :]]  # fmt: skip
    else:
        s = plant.state
        q = tuple(s.quaternion_wxyz)
        row = [t_s, *s.position_ned_m, *s.velocity_ned_m_s, *q, *quat_to_euler(q),
               *s.omega_body_rad_s, *plant.effectiveness, *s.rotor_speed_rad_s, *plant.nu_true,
               *u_bar_applied, *plant.wind_ned_m_s]  # fmt: skip
    if sensors is not None:
        row += sensors.gps_error_ned_m
    return row


def plant_writer(plant, sensors=None):
    """write(row, t_s, u_bar_applied): fills `row` (a float64 row of plant_layout(N, sensors is
    not None), e.g. `TraceRecorder.next_row()`) with plant_values(plant, t_s, u_bar_applied,
    sensors): the plant's compiled `trace_writer` where it has one, else plant_values."""
    make = getattr(plant, "trace_writer", None)
    fast = make(sensors) if make is not None else None
    if fast is not None:
        return fast

    def write(row, t_s, u_bar_applied):
        row[:] = plant_values(plant, t_s, u_bar_applied, sensors)

    return write


def plant_row(plant, t_s: float, u_bar_applied, sensors=None) -> dict:
    """`plant_values` as a dict {key: float or tuple}."""
    v = plant_values(plant, t_s, u_bar_applied, sensors)
    return plant_layout(
        _rotors(plant_layout, len(v), sensors is not None), sensors is not None
    ).as_dict(v)


@functools.cache
def controller_layout(n_rotors: int) -> RowLayout:
    """The controller's trace row (`controller_values`; module docstring: keys and units)."""
    n = int(n_rotors)
    return RowLayout([
        ("t_s", ()), ("pos_est_ned_m", (3,)), ("vel_est_ned_m_s", (3,)), ("pos_cmd_ned_m", (3,)),
        ("pos_ref_ned_m", (3,)), ("vel_ref_ned_m_s", (3,)), ("yaw_rate_cmd_rad_s", ()),
        ("gyro_rad_s", (3,)), ("omega_cmd_body_rad_s", (3,)), ("z_des_ned", (3,)),
        ("euler_est_rad", (3,)), ("lam_hat", (n,)), ("lam_hat_nss", (n,)),
        ("lam_hat_no_nss", (n,)), ("nu_d", (4,)), ("nu_alloc", (4,)), ("u_bar_cmd", (n,)),
        ("controller_step_us", ()),
    ])  # fmt: skip


def controller_values(ctrl, t_s: float) -> list:
    """The flat row of `controller_layout(N)` (one list display, no dict, no arrays)."""
    pos = ctrl.position
    att = ctrl.attitude
    nav = ctrl.nav
    lists = getattr(ctrl, "trace_lists", None)  # the controller's values without arrays
    if lists is not None:
        lam, u_bar, nu_alloc = lists()
    else:
        lam, u_bar, nu_alloc = _tup(ctrl.lam_hat), _tup(ctrl.u_bar), _tup(ctrl.nu_alloc)
    sh = ctrl.shadow
    if sh is None:
        shadow = (math.nan,) * len(lam)
    else:
        shadow = sh.lam_hat_list() if hasattr(sh, "lam_hat_list") else _tup(sh.lam_hat)
    nss_lam, no_nss_lam = (lam, shadow) if ctrl.cfg.nss else (shadow, lam)
    R = ctrl.R_IB
    x_c = ctrl.x_c if ctrl.x_c is not None else _NAN3
    if not ctrl.position_started:
        ref = _NAN6
    elif hasattr(pos, "reference_list"):  # x_d, v_d in one read
        ref = pos.reference_list()
    else:
        ref = [*pos.x_d, *pos.v_d]
    if hasattr(att, "z_d_e_a_omega_d_list"):  # z_d, e_a, omega_d in one read
        a = att.z_d_e_a_omega_d_list()
        omega_d, z_d = a[6:9], a[0:3]
    else:
        omega_d, z_d = att.omega_d, att.z_d
    return [
        t_s, *nav.position_ned_m, *nav.velocity_ned_m_s, *x_c, *ref, ctrl.omega_z_c,
        *ctrl.gyro, *omega_d, *z_d,
        math.atan2(R[7], R[8]), math.asin(max(-1.0, min(1.0, -R[6]))), math.atan2(R[3], R[0]),
        *lam, *nss_lam, *no_nss_lam, *ctrl.nu_d, *nu_alloc, *u_bar, ctrl.step_time_us,
    ]  # fmt: skip


def controller_writer(ctrl):
    """write(row, t_s): fills `row` (a float64 row of controller_layout(N)) with
    controller_values(ctrl, t_s): the controller's compiled `trace_writer` where it has one,
    else controller_values."""
    make = getattr(ctrl, "trace_writer", None)
    fast = make() if make is not None else None
    if fast is not None:
        return fast

    def write(row, t_s):
        row[:] = controller_values(ctrl, t_s)

    return write


def controller_row(ctrl, t_s: float) -> dict:
    """`controller_values` as a dict {key: float or tuple}."""
    v = controller_values(ctrl, t_s)
    return controller_layout(_rotors(controller_layout, len(v))).as_dict(v)


def _rotors(layout_of, width: int, *args) -> int:
    """The rotor count whose `layout_of(n, *args)` is `width` numbers wide."""
    base = layout_of(0, *args).width
    return (width - base) // (layout_of(1, *args).width - base)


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
