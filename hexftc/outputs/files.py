"""Atomic output files: a reader (launch, figures, a user's `cat`) sees the old file or the new
one, never a part, whatever stops the writer (kill -9, full disk, an exception mid-write).

Each writer fills a temporary file in the destination's directory, fsyncs it and renames it
over the destination with `os.replace` (atomic on POSIX within one file system; the same
directory guarantees that). A failed write removes the temporary file and leaves the old
destination untouched.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np


def _temp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def replace_atomically(path, write: Callable[[BinaryIO], None]) -> None:
    """`write(fh)` into a temporary file next to `path`, then `os.replace` it onto `path`."""
    path = Path(path)
    tmp = _temp_path(path)
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path, text: str) -> None:
    replace_atomically(path, lambda fh: fh.write(text.encode()))


def write_json_atomic(path, obj, indent: int | None = 2) -> None:
    """`obj` as JSON (+ newline) at `path`, atomically; json.dumps errors leave no file."""
    write_text_atomic(path, json.dumps(obj, indent=indent) + "\n")


NPZ_COMPRESSLEVEL = 1  # zlib level of savez_atomic (numpy's savez_compressed: 6)


def _savez(fh: BinaryIO, arrays: dict, compressed: bool) -> None:
    """`np.savez(_compressed)` (the same .npz: one NAME.npy member per key, zip64) at zlib
    level NPZ_COMPRESSLEVEL: the paper flight's 40 MB trace in 0.80 s instead of 1.49 s, a file
    1 % larger (24.4 against 24.2 MB)."""
    method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    level = NPZ_COMPRESSLEVEL if compressed else None
    with zipfile.ZipFile(fh, "w", compression=method, compresslevel=level, allowZip64=True) as zf:
        for key, val in arrays.items():
            with zf.open(f"{key}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(val), allow_pickle=True)


def savez_atomic(path, arrays: dict, compressed: bool = True) -> None:
    """`arrays` as an .npz at `path` (exactly that name: no ".npz" appended), atomically."""
    replace_atomically(path, lambda fh: _savez(fh, arrays, compressed))


def close_all(steps, who: str) -> list[str]:
    """Call every step of a close path even if an earlier one fails (one stderr line each);
    the failures' one-line descriptions."""
    failed = []
    for step in steps:
        try:
            step()
        except Exception as exc:  # noqa: BLE001 - the next file must still be written
            name = getattr(step, "__name__", repr(step))
            failed.append(f"{name}: {exc!r}")
            print(f"{who}: closing, {failed[-1]}", file=sys.stderr)
    return failed


def close_outputs(who: str, trace, stats_path, stats, more=()) -> list[str]:
    """The close path of a shell process (plant, companion): the streamed trace (the rows held
    in memory), the statistics file (`stats()` now, written atomically) if asked for, then
    `more` (tlog, sockets, ...), each even if one before failed (`close_all`)."""

    def close_trace() -> None:
        if trace is not None:
            trace.close()

    def write_stats() -> None:
        if stats_path:
            write_json_atomic(stats_path, stats())

    return close_all([close_trace, write_stats, *more], who)


def jsonable(x):
    """`x` with numpy scalars/arrays, tuples, dataclasses and pydantic models turned into JSON
    types; non-finite floats become null (summary.json must be strict JSON). Dataclass fields
    named `_...` (derived caches) are left out, as pydantic leaves out private attributes."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer | np.bool_):
        return x.item()
    if isinstance(x, type):
        return x
    if dataclasses.is_dataclass(x):
        fields = dataclasses.fields(x)
        return {f.name: jsonable(getattr(x, f.name)) for f in fields if f.name[0] != "_"}
    if callable(getattr(x, "model_dump", None)):  # a pydantic v2 model
        return jsonable(x.model_dump())
    return x
