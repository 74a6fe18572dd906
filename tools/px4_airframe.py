"""A PX4 parameter file (CA_ROTOR_COUNT, CA_ROTORn_*) as a hexftc airframe file.

    .venv/bin/python tools/px4_airframe.py PARAMS --out AIRFRAME.toml [--base firefly]
                                              [--omega-max RAD_S] [--description TEXT]

PARAMS is a QGroundControl parameter file (`sysid compid NAME VALUE type` per line, tabs) or
a PX4 airframe script (`param set[-default] NAME VALUE`, also several per line with `;`).
Read: CA_ROTOR_COUNT and, for n = 0 .. count - 1, CA_ROTORn_PX/PY/PZ (default 0),
CA_ROTORn_AX/AY/AZ (default 0, 0, -1), CA_ROTORn_CT (default 6.5), CA_ROTORn_KM (default 0.05),
PX4's own defaults. The conventions (docs/airframes.md, "PX4"):

- PX4's rotor n (0-based) is our rotor n + 1; positions and axes are body FRD in both;
- KM > 0 is a counter-clockwise rotor ("ccw"), KM < 0 clockwise; k_M_m = |KM| (KM = 0, no
  drag moment, is refused: the spin direction is unknown and k_M_m must be > 0);
- PX4's CT is the thrust in N at full normalised command (thrust = CT u^2, u in [0, 1]); ours
  is per squared rotor speed, so k_T_N_s2 = CT / omega_max^2 with omega_max the base airframe's
  (or --omega-max): the same thrust at full command, the rotor speed scale taken from the base;
- what PX4's geometry does not hold (mass, inertia, rotor speed limits, motor time constant,
  drag, rotor radius) comes from --base (default: the Firefly).

A shared k_T_N_s2 / k_M_m is written when every rotor has the same one, otherwise per rotor.
The result is validated as a vehicle; any mistake is one line and exit code 2.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hexftc.model import airframe as af  # noqa: E402
from hexftc.model.config import ConfigError  # noqa: E402
from hexftc.model.vehicle import Vehicle  # noqa: E402

PX4_DEFAULTS = {"PX": 0.0, "PY": 0.0, "PZ": 0.0, "AX": 0.0, "AY": 0.0, "AZ": -1.0,
                "CT": 6.5, "KM": 0.05}  # fmt: skip
_SET = re.compile(r"^\s*param\s+set(?:-default)?\s+(\S+)\s+(\S+)")


class Px4Error(ValueError):
    """A parameter file that cannot be turned into an airframe; one line."""


def parse_params(text: str) -> dict[str, str]:
    """NAME -> value text, from QGC parameter files and `param set[-default]` lines."""
    out = {}
    for line in text.splitlines():
        line = line.split("#", 1)[0]
        for stmt in line.split(";"):
            m = _SET.match(stmt)
            if m:
                out[m.group(1)] = m.group(2)
                continue
            parts = stmt.split()
            if len(parts) >= 4 and parts[0].isdigit() and parts[1].isdigit():
                out[parts[2]] = parts[3]
    return out


def _number(params: dict, name: str, default=None) -> float:
    if name not in params:
        if default is None:
            raise Px4Error(f"{name}: missing")
        return default
    try:
        return float(params[name])
    except ValueError:
        raise Px4Error(f"{name} = {params[name]!r}: not a number") from None


def airframe_table(
    params: dict,
    base: str = "firefly",
    omega_max_rad_s: float | None = None,
    description: str | None = None,
) -> dict:
    """The airframe file's table (vehicle fields and [[rotors]]) of PX4 parameters."""
    n = _number(params, "CA_ROTOR_COUNT")
    if not n.is_integer() or not af.MIN_ROTORS <= n <= af.MAX_ROTORS:
        raise Px4Error(
            f"CA_ROTOR_COUNT = {params['CA_ROTOR_COUNT']}: must be an integer "
            f"{af.MIN_ROTORS}..{af.MAX_ROTORS}"
        )
    table = af.read_table(af.airframe_path(base))
    table.pop("rotors", None)
    w_max = table.get("omega_max_rad_s", Vehicle().omega_max_rad_s)
    if omega_max_rad_s is not None:
        w_max = table["omega_max_rad_s"] = float(omega_max_rad_s)
    rotors, k_T, k_M = [], [], []
    for i in range(int(n)):
        v = {k: _number(params, f"CA_ROTOR{i}_{k}", d) for k, d in PX4_DEFAULTS.items()}
        if v["KM"] == 0.0:
            raise Px4Error(f"CA_ROTOR{i}_KM = 0: no drag moment, spin direction unknown")
        if not v["CT"] > 0.0:
            raise Px4Error(f"CA_ROTOR{i}_CT = {v['CT']:g}: must be > 0")
        k_T.append(v["CT"] / w_max**2)
        k_M.append(abs(v["KM"]))
        rotors.append({
            "position_m": [v["PX"], v["PY"], v["PZ"]],
            "axis": [v["AX"], v["AY"], v["AZ"]],
            "direction": "ccw" if v["KM"] > 0 else "cw",
        })  # fmt: skip
    for key, vals in (("k_T_N_s2", k_T), ("k_M_m", k_M)):
        if len(set(vals)) == 1:
            table[key] = vals[0]
        else:
            for r, x in zip(rotors, vals, strict=True):
                r[key] = x
    table["description"] = description or f"from PX4 parameters ({int(n)} rotors)"
    table["rotors"] = rotors
    return table


def _toml_value(x) -> str:
    if isinstance(x, str):
        return '"' + x.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(x, list | tuple):
        return "[" + ", ".join(_toml_value(e) for e in x) + "]"
    return repr(float(x)) if isinstance(x, float) else repr(x)


def toml_text(table: dict) -> str:
    """The airframe table as TOML: the vehicle keys, then one [[rotors]] table per rotor."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in table.items() if k != "rotors"]
    for i, r in enumerate(table["rotors"]):
        lines += ["", f"[[rotors]]  # rotor {i + 1} (PX4 CA_ROTOR{i})"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in r.items()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("params", help="PX4 parameter file or airframe script")
    p.add_argument("--out", required=True, help="airframe .toml to write")
    p.add_argument("--base", default="firefly", help="airframe for what PX4 does not hold")
    p.add_argument("--omega-max", type=float, help="rotor speed at full command (rad/s)")
    p.add_argument("--description", help="the airframe's description")
    args = p.parse_args(argv)
    try:
        text = Path(args.params).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        print(f"px4_airframe: {args.params}: cannot read: {e}", file=sys.stderr)
        return 2
    try:
        table = airframe_table(parse_params(text), args.base, args.omega_max, args.description)
        Vehicle.from_overrides(table)  # a valid vehicle, or the one-line reason
    except (Px4Error, ConfigError) as e:
        print(f"px4_airframe: {args.params}: {e}", file=sys.stderr)
        return 2
    head = f"# From the PX4 parameters in {Path(args.params).name} (tools/px4_airframe.py).\n"
    Path(args.out).write_text(head + toml_text(table))
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
