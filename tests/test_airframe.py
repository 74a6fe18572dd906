"""The airframe as data (hexftc/model/airframe.py, Vehicle.rotors; docs/airframes.md): the
Firefly bit for bit as before, PX4's effectiveness, the shipped airframes, every kind of bad
airframe (one line naming the key), scenarios naming airframes, the PX4 parameter reader."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import px4_airframe  # tools/ (pytest pythonpath)
import pytest

from hexftc.model import airframe as af
from hexftc.model.config import ConfigError
from hexftc.model.vehicle import (
    G_M_S2,
    ROTOR_AZIMUTH_DEG,
    ROTOR_YAW_SIGN,
    Vehicle,
    VehicleError,
)
from hexftc.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parent.parent
N_ROTORS = 6  # the Firefly's


def _bits(a) -> bytes:
    return np.ascontiguousarray(a, dtype=float).tobytes()


# -- the Firefly, bit for bit ---------------------------------------------------------------------
def test_firefly_matrices_are_bit_identical_to_the_hard_coded_hexacopter():
    """The formulas of hexftc/model/vehicle.py before airframes were data (6 rotors at
    30 + 60k deg, one k_T, one k_M), recomputed here: every derived array equal bit for bit."""
    v = Vehicle()
    kT, kM, l = v.k_T_N_s2, v.k_M_m * v.k_T_N_s2, v.arm_length_m
    az = np.radians(ROTOR_AZIMUTH_DEG)
    pos = np.stack([l * np.cos(az), l * np.sin(az), np.zeros(N_ROTORS)], axis=1)
    B = np.zeros((4, N_ROTORS))
    B[0] = kT
    B[1] = -kT * pos[:, 1]
    B[2] = kT * pos[:, 0]
    B[3] = kM * np.array(ROTOR_YAW_SIGN)
    B[np.abs(B) < 1e-15] = 0.0
    u_min = np.full(N_ROTORS, v.omega_min_rad_s**2)
    u_max = np.full(N_ROTORS, v.omega_max_rad_s**2)
    S = np.diag(u_max - u_min)
    omega_hover = math.sqrt(v.mass_kg * G_M_S2 / (N_ROTORS * kT))
    assert _bits(v.B_nu_omega) == _bits(B)
    assert _bits(v.rotor_position_frd_m) == _bits(pos)
    assert _bits(v.rotor_yaw_sign) == _bits(ROTOR_YAW_SIGN)
    assert _bits(v.u_min) == _bits(u_min) and _bits(v.u_max) == _bits(u_max)
    assert _bits(v.S) == _bits(S) and _bits(v.B_bar) == _bits(B @ S)
    assert v.omega_hover_rad_s == omega_hover
    assert v.u_bar_hover == (omega_hover**2 - u_min[0]) / (u_max[0] - u_min[0])
    assert v.k_M_N_m_s2 == kM and v.n_rotors == 6 and v.mav_type == "HEXAROTOR"


def test_the_firefly_file_is_the_default_vehicle():
    v0, v1 = Vehicle(), Vehicle(airframe="firefly")
    for f in dataclasses.fields(Vehicle):
        if f.name != "airframe":
            assert getattr(v0, f.name) == getattr(v1, f.name), f.name
    assert _bits(v0.B_nu_omega) == _bits(v1.B_nu_omega) and v1.airframe == "firefly"
    # the Firefly's spins: rotors 2, 4, 6 counter-clockwise seen from above give +N
    assert [r.direction for r in v0.rotors] == ["cw", "ccw"] * 3
    assert np.all(np.sign(v0.B_nu_omega[3]) == ROTOR_YAW_SIGN)


# -- effectiveness: PX4's formula against per-rotor forces and moments ----------------------------
def _random_rotors(rng, n):
    rotors = []
    for i in range(n):
        az = 360.0 * i / n + rng.uniform(-5, 5)
        r = rng.uniform(0.2, 0.4)
        tilt = math.radians(rng.uniform(0, 30))
        tdir = rng.uniform(0, 2 * math.pi)
        axis = [math.sin(tilt) * math.cos(tdir), math.sin(tilt) * math.sin(tdir), -math.cos(tilt)]
        rotors.append(
            {
                "position_m": [r * math.cos(math.radians(az)), r * math.sin(math.radians(az)),
                               rng.uniform(-0.05, 0.05)],
                "axis": [2.5 * a for a in axis],  # not unit: normalised by the schema
                "direction": "ccw" if rng.random() < 0.5 else "cw",
                "k_T_N_s2": float(rng.uniform(5e-6, 1e-5)),
                "k_M_m": float(rng.uniform(0.01, 0.03)),
            }
        )  # fmt: skip
    return rotors


@pytest.mark.parametrize("seed", range(5))
def test_wrench_is_the_sum_of_each_rotors_force_and_moment(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 13))
    v = Vehicle(rotors=_random_rotors(rng, n), rotor_radius_m=0.02)
    u = rng.uniform(1e4, 7e5, n)
    F, M = np.zeros(3), np.zeros(3)
    for i, r in enumerate(v.rotors):
        a = np.array(r.axis) / np.linalg.norm(r.axis)
        thrust = r.k_T_N_s2 * u[i]
        F += thrust * a
        # r x F, plus the drag torque opposing the spin: a ccw rotor (seen from above) pushes
        # the body about -a (about +z_B, i.e. +N, when upright)
        s = 1.0 if r.direction == "ccw" else -1.0
        M += np.cross(r.position_m, thrust * a) - s * r.k_M_m * thrust * a
    w = v.B_wrench_omega @ u
    np.testing.assert_allclose(w[:3], F, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(w[3:], M, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(v.B_nu_omega @ u, [-F[2], *M], rtol=1e-12, atol=1e-12)
    assert v.B_wrench_omega.shape == (6, n) and v.B_nu_omega.shape == (4, n)
    assert v.u_min.shape == v.u_max.shape == (n,)
    assert v.B_nu_omega[0] @ np.full(n, v.omega_hover_rad_s**2) == pytest.approx(
        v.mass_kg * G_M_S2, rel=1e-12
    )


def test_an_upright_ccw_rotor_yaws_the_body_right_as_px4_km_positive():
    rotors = [{"azimuth_deg": 45.0 + 90 * k, "direction": d}
              for k, d in enumerate(["ccw", "cw", "ccw", "cw"])]  # fmt: skip
    v = Vehicle(rotors=rotors)
    assert v.B_nu_omega[3, 0] == pytest.approx(v.k_M_m * v.k_T_N_s2) and v.B_nu_omega[3, 1] < 0
    # rotor 1 front-right: more thrust rolls left (L < 0) and pitches up (M > 0)
    assert v.B_nu_omega[1, 0] < 0 and v.B_nu_omega[2, 0] > 0


def test_tilted_hexacopter_lateral_thrust_cancels_and_yaw_authority_grows():
    v, f = Vehicle(airframe="hexa_tilted"), Vehicle()
    u = np.full(6, v.omega_hover_rad_s**2)
    # the axes are written to 9 digits: lateral force < 1e-8 of the hover thrust
    np.testing.assert_allclose(v.B_wrench_omega[:2] @ u, 0.0, atol=1e-8 * v.hover_thrust_N)
    assert v.B_nu_omega[0, 0] == pytest.approx(f.k_T_N_s2 * math.cos(math.radians(15)), rel=1e-8)
    ratio = abs(v.B_nu_omega[3, 0]) / abs(f.B_nu_omega[3, 0])
    assert ratio == pytest.approx(math.cos(math.radians(15)) + 0.215 * math.sin(math.radians(15))
                                  / 0.016, rel=1e-8)  # fmt: skip


# -- shipped airframes ----------------------------------------------------------------------------
def test_the_shipped_airframes():
    names = af.shipped_airframes()
    for need in ("firefly", "hexa_ppnnpn", "quad_x", "octo_x", "octo_coax_x8", "hexa_y6",
                 "hexa_tilted", "hexa_x_ardupilot"):  # fmt: skip
        assert need in names
    counts = {n: Vehicle(airframe=n).n_rotors for n in names}
    assert counts["quad_x"] == 4 and counts["octo_x"] == counts["octo_coax_x8"] == 8
    for n in names:  # balanced: equal speeds give no moment, spins sum to zero
        v = Vehicle(airframe=n)
        u = np.full(v.n_rotors, v.omega_hover_rad_s**2)
        np.testing.assert_allclose(v.B_nu_omega[1:] @ u, 0.0, atol=1e-9)
        assert v.description and sum(v.rotor_yaw_sign) == 0
    pp = Vehicle(airframe="hexa_ppnnpn")
    assert "".join("P" if r.direction == "cw" else "N" for r in pp.rotors) == "PPNNPN"
    y6 = Vehicle(airframe="hexa_y6")
    p = y6.rotor_position_frd_m
    assert np.allclose(p[0, :2], p[1, :2]) and p[1, 2] - p[0, 2] == pytest.approx(0.07)


def test_hexa_x_ardupilot_is_ardupilots_motor_table():
    """AP_MotorsMatrix::setup_hexa_matrix, MOTOR_FRAME_TYPE_X: (angle, yaw factor) per motor
    number; ArduPilot's roll factor cos(angle + 90) and pitch factor cos(angle)."""
    ap = [(90, -1), (-90, 1), (-30, -1), (150, 1), (30, 1), (-150, -1)]  # CW = -1, CCW = +1
    v = Vehicle(airframe="hexa_x_ardupilot")
    for i, (angle, yaw) in enumerate(ap):
        roll_fac, pitch_fac = math.cos(math.radians(angle + 90)), math.cos(math.radians(angle))
        # ArduPilot's factors are the signs of the motor's roll (L = -k_T y) and pitch
        # (M = k_T x) moments: more thrust on the right motor (90 deg, factor -1) rolls left
        assert v.B_nu_omega[1, i] / (v.k_T_N_s2 * v.arm_length_m) == pytest.approx(roll_fac)
        assert v.B_nu_omega[2, i] / (v.k_T_N_s2 * v.arm_length_m) == pytest.approx(pitch_fac)
        assert np.sign(v.B_nu_omega[3, i]) == yaw
    for name in ("mass_kg", "inertia_kg_m2", "k_T_N_s2", "k_M_m", "omega_max_rad_s"):
        assert getattr(v, name) == getattr(Vehicle(), name)


# -- bad airframes: one line naming the key --------------------------------------------------------
def _err(**kw) -> str:
    with pytest.raises(VehicleError) as e:
        Vehicle.from_overrides(kw)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def _quad(**rotor_keys):
    rs = [{"azimuth_deg": 45.0 + 90 * k, "direction": "ccw" if k % 2 == 0 else "cw"}
          for k in range(4)]  # fmt: skip
    rs[2] = {**rs[2], **rotor_keys}
    return rs


@pytest.mark.parametrize(
    "overrides, needle",
    [
        ({"rotors": []}, "vehicle.rotors = 0: must be 4 to 12 rotors"),
        ({"rotors": _quad()[:3]}, "vehicle.rotors = 3: must be 4 to 12"),
        (
            {
                "rotors": [{"azimuth_deg": 30.0 * k, "direction": "cw"} for k in range(13)],
                "arm_length_m": 2.0,
            },
            "vehicle.rotors = 13: must be 4 to 12",
        ),
        (
            {"rotors": _quad(axis=[0, 0, 0])},
            "vehicle.rotors[2].axis = [0.0, 0.0, 0.0]: must not be zero",
        ),
        ({"rotors": _quad(axis=[0, 0, 1])}, "rotors[2].axis = [0.0, 0.0, 1.0]: must point up"),
        ({"rotors": _quad(axis=[1, 0, 0])}, "rotors[2].axis = [1.0, 0.0, 0.0]: must point up"),
        ({"rotors": _quad(axis=[0, float("nan"), -1])}, "rotors[2].axis[1] = nan: must be finite"),
        ({"rotors": _quad(axis=[0, -1])}, "rotors[2].axis"),
        ({"rotors": _quad(direction="up")}, "rotors[2].direction = 'up': must be one of"),
        ({"rotors": [{"azimuth_deg": 45.0}] + _quad()[1:]}, "vehicle.rotors[0].direction: missing"),
        (
            {"rotors": _quad(position_m=[0.1, 0.1, 0])},
            "rotors[2].position_m = (0.1, 0.1, 0.0): give exactly one of position_m, azimuth_deg",
        ),
        ({"rotors": [{"direction": "cw"}] + _quad()[1:]}, "give exactly one of"),
        (
            {"rotors": [{"position_m": [0.2, 0, 0], "z_m": 0.1, "direction": "cw"}] + _quad()[1:]},
            "rotors[0].z_m = 0.1: only with azimuth_deg",
        ),
        (
            {"rotors": _quad(position_m=[11.0, 0, 0], azimuth_deg=None)},
            "rotors[2].position_m[0] = 11.0: must be within -10..10",
        ),
        ({"rotors": _quad(spin="cw")}, "rotors[2].spin = 'cw': unknown key (known: direction,"),
        ({"rotors": _quad(k_T_N_s2=0.0)}, "rotors[2].k_T_N_s2 = 0.0: must be > 0"),
        (
            {"rotors": _quad(omega_min_rad_s=900.0)},
            "rotors[2].omega_min_rad_s = 900.0: must be < omega_max_rad_s = 838.0",
        ),
        (
            {"rotors": _quad(azimuth_deg=46.0)},
            "vehicle.rotors[2] = [0.1494, 0.1547, 0.0]: rotor 3 "
            "collides with rotor 1: hubs 0.00375 m apart in plan view",
        ),
        ({"rotors": _quad(), "arm_length_m": 0.14}, "rotor 2 collides with rotor 1: hubs 0.198 m"),
        (
            {"rotors": _quad(azimuth_deg=45.0, z_m=0.02)},
            "and 0.02 m in height (coaxial rotors need 0.025 m)",
        ),
        ({"rotor_radius_m": 0.2}, "rotor 2 collides with rotor 1"),
        ({"rotors": "six"}, "vehicle.rotors = 'six': must be"),
        ({"airframe": ""}, "vehicle.airframe = '': must be a non-empty string"),
        ({"airframe": 3}, "vehicle.airframe = 3: must be a string"),
        (
            {"airframe": "hexa_nine"},
            "vehicle.airframe = 'hexa_nine': unknown airframe (shipped: firefly,",
        ),
        ({"airframe": "nowhere/x.toml"}, "nowhere/x.toml: cannot read: No such file"),
        (  # what flying adds: the rotors must lift the vehicle
            {"airframe": "quad_x", "mass_kg": 3.0},
            "vehicle.mass_kg = 3.0: the rotors lift at most 24.01 N at full speed, not the "
            "weight m g = 29.42 N: it cannot fly",
        ),
        (
            {"rotors": _quad(omega_max_rad_s=200.0), "mass_kg": 1.9},  # one rotor too slow
            "vehicle.mass_kg = 1.9: the rotors lift at most 18.35 N",
        ),
    ],
)
def test_bad_airframe_is_one_line_naming_the_key(overrides, needle):
    assert needle in _err(**overrides)


def test_coaxial_rotors_with_the_gap_are_fine():
    v = Vehicle.from_overrides({"rotors": _quad(azimuth_deg=45.0, z_m=0.03)})
    assert v.n_rotors == 4


@pytest.mark.parametrize(
    "content, needle",
    [
        (b"mass_kg = ", "not valid TOML"),
        (b"\xff\xfe mass", "not UTF-8 text"),
        (b'airframe = "firefly"\n', "an airframe file cannot name another one"),
        (
            b"mass_kg = 1.0\n[[rotors]]\nazimuth_deg = 0\ndirection = 'cw'\n",
            "rotors = 1: must be 4 to 12",
        ),
        (b"mass_kg = -1.0\n", "bad.toml: mass_kg = -1.0: must be > 0 kg"),
        (b"masse_kg = 1.0\n", "bad.toml: masse_kg = 1.0: unknown key (known: mass_kg,"),
        (
            b"[[rotors]]\nazimuth_deg = 0\naxis = [0, 0, 0]\ndirection = 'cw'\n" * 4,
            "bad.toml: rotors[0].axis = [0.0, 0.0, 0.0]: must not be zero",
        ),
        (
            b"mass_kg = 5.0\n"
            + b"".join(
                b"[[rotors]]\nazimuth_deg = %d\ndirection = '%s'\n" % (45 + 90 * k, d)
                for k, d in enumerate((b"ccw", b"cw", b"ccw", b"cw"))
            ),
            "bad.toml: mass_kg = 5.0: the rotors lift at most 24.01 N",
        ),
    ],
)
def test_bad_airframe_file_is_one_line_naming_the_file(tmp_path, content, needle):
    p = tmp_path / "bad.toml"
    p.write_bytes(content)
    msg = _err(airframe=str(p))
    assert msg.startswith(f"vehicle.airframe = '{p}': ") and needle in msg


def test_an_unreadable_airframe_file(tmp_path):
    assert "cannot read" in _err(airframe=str(tmp_path) + "/")  # a directory
    (tmp_path / "big.toml").write_bytes(b"#" * (af.MAX_FILE_BYTES + 1))
    assert "larger than" in _err(airframe=str(tmp_path / "big.toml"))


# -- scenarios ------------------------------------------------------------------------------------
def _scenario(tmp_path, text: str):
    p = tmp_path / "sc" / "s.toml"
    p.parent.mkdir(exist_ok=True)
    p.write_text("duration_s = 2.0\n" + text)
    return p


def test_scenario_airframe_file_is_relative_to_the_scenario_and_its_keys_override(tmp_path):
    (tmp_path / "sc" / "frames").mkdir(parents=True)
    src = (af.AIRFRAME_DIR / "hexa_ppnnpn.toml").read_text()
    (tmp_path / "sc" / "frames" / "pp.toml").write_text(src)
    s = load_scenario(
        _scenario(tmp_path, '[vehicle]\nairframe = "frames/pp.toml"\nmass_kg = 1.7\n')
    )
    assert s.vehicle.mass_kg == 1.7 and s.vehicle.airframe == str(tmp_path / "sc/frames/pp.toml")
    assert s.vehicle.rotors == Vehicle(airframe="hexa_ppnnpn").rotors
    # re-validation (dataclasses.replace) does not depend on the working directory
    assert dataclasses.replace(s, duration_s=1.0).vehicle == s.vehicle


def test_scenario_inline_rotors_and_shipped_names(tmp_path):
    rotors = "".join(
        f'[[vehicle.rotors]]\nazimuth_deg = {30 + 60 * k}.0\ndirection = "{d}"\n'
        for k, d in enumerate(["cw", "cw", "ccw", "ccw", "cw", "ccw"])
    )
    s = load_scenario(_scenario(tmp_path, rotors))
    assert [r.direction for r in s.vehicle.rotors] == [
        r.direction for r in Vehicle(airframe="hexa_ppnnpn").rotors
    ]
    s = load_scenario(_scenario(tmp_path, '[vehicle]\nairframe = "hexa_y6"\n'))
    assert s.vehicle.n_rotors == 6 and s.vehicle.rotor_position_frd_m[1, 2] == 0.035


@pytest.mark.parametrize("name", ["quad_x", "octo_x", "hexa_tilted"])
def test_a_scenario_takes_any_airframe_and_checks_rotor_numbers_against_it(tmp_path, name):
    s = load_scenario(_scenario(tmp_path, f'[vehicle]\nairframe = "{name}"\n'))
    n = s.vehicle.n_rotors
    assert s.effectiveness_at(0.0) == (1.0,) * n
    fault = f"[[faults]]\nt_s = 1.0\nrotor = {n + 1}\neffectiveness = 0.0\n"
    with pytest.raises(ScenarioError, match=rf"faults\[0\].rotor = {n + 1}: must be 1..{n}"):
        load_scenario(_scenario(tmp_path, f'[vehicle]\nairframe = "{name}"\n' + fault))


@pytest.mark.pair
def test_hexftc_sim_of_a_bad_airframe_is_one_line_exit_2(tmp_path):
    p = _scenario(tmp_path, '[vehicle]\nairframe = "frames/missing.toml"\n')
    cmd = [sys.executable, "-m", "hexftc.cli", "sim", str(p), "--out", str(tmp_path / "o")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "vehicle.airframe = 'frames/missing.toml'" in r.stderr and "cannot read" in r.stderr


# -- PX4 parameters ------------------------------------------------------------------------------
PX4_QUAD = """# QGroundControl parameter file
# Vehicle-Id Component-Id Name Value Type
1\t1\tCA_ROTOR_COUNT\t4\t6
1\t1\tCA_ROTOR0_PX\t0.15\t9
1\t1\tCA_ROTOR0_PY\t0.25\t9
1\t1\tCA_ROTOR0_KM\t0.05\t9
1\t1\tCA_ROTOR1_PX\t-0.15\t9
1\t1\tCA_ROTOR1_PY\t-0.19\t9
1\t1\tCA_ROTOR1_KM\t0.05\t9
1\t1\tCA_ROTOR1_CT\t7.5\t9
1\t1\tCA_ROTOR2_PX\t0.15\t9
1\t1\tCA_ROTOR2_PY\t-0.25\t9
1\t1\tCA_ROTOR2_KM\t-0.05\t9
1\t1\tCA_ROTOR3_PX\t-0.15\t9
1\t1\tCA_ROTOR3_PY\t0.19\t9
1\t1\tCA_ROTOR3_KM\t-0.05\t9
1\t1\tCA_ROTOR3_AX\t0.2\t9
1\t1\tCA_ROTOR3_AZ\t-0.98\t9
"""


def test_px4_parameters_give_px4s_effectiveness(tmp_path):
    src, out = tmp_path / "quad.params", tmp_path / "quad.toml"
    src.write_text(PX4_QUAD)
    assert px4_airframe.main([str(src), "--out", str(out)]) == 0
    v = Vehicle(airframe=str(out))
    params = px4_airframe.parse_params(PX4_QUAD)
    w2 = v.omega_max_rad_s**2
    for i in range(4):  # PX4's computeEffectivenessMatrix, per full normalised command
        g = lambda k, d: float(params.get(f"CA_ROTOR{i}_{k}", d))  # noqa: B023
        p = np.array([g("PX", 0), g("PY", 0), g("PZ", 0)])
        a = np.array([g("AX", 0), g("AY", 0), g("AZ", -1)])
        a /= np.linalg.norm(a)
        ct, km = g("CT", 6.5), g("KM", 0.05)
        np.testing.assert_allclose(v.B_wrench_omega[:3, i] * w2, ct * a, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(v.B_wrench_omega[3:, i] * w2, ct * np.cross(p, a) - ct * km * a,
                                   rtol=1e-12, atol=1e-15)  # fmt: skip
    assert [r.direction for r in v.rotors] == ["ccw", "ccw", "cw", "cw"]
    assert v.k_M_m == 0.05 and v.rotors[1].k_T_N_s2 == pytest.approx(7.5 / w2)


def test_px4_airframe_script_lines(tmp_path):
    text = "param set-default CA_ROTOR_COUNT 4\n" + "".join(
        f"param set-default CA_ROTOR{i}_PX {x}; param set-default CA_ROTOR{i}_PY {y}\n"
        f"param set CA_ROTOR{i}_KM {km}  # comment\n"
        for i, (x, y, km) in enumerate([(0.2, 0.2, 0.05), (-0.2, -0.2, 0.05), (0.2, -0.2, -0.05),
                                        (-0.2, 0.2, -0.05)])
    )  # fmt: skip
    table = px4_airframe.airframe_table(px4_airframe.parse_params(text))
    v = Vehicle.from_overrides(table)
    assert v.k_T_N_s2 == pytest.approx(6.5 / 838.0**2) and v.n_rotors == 4
    np.testing.assert_allclose(v.rotor_position_frd_m[2], [0.2, -0.2, 0.0])


@pytest.mark.parametrize(
    "text, needle",
    [
        ("1\t1\tCA_ROTOR0_PX\t0.1\t9\n", "CA_ROTOR_COUNT: missing"),
        ("param set CA_ROTOR_COUNT 3\n", "CA_ROTOR_COUNT = 3: must be an integer 4..12"),
        (
            "param set CA_ROTOR_COUNT 4\nparam set CA_ROTOR2_KM 0\n",
            "CA_ROTOR2_KM = 0: no drag moment",
        ),
        (
            "param set CA_ROTOR_COUNT 4\nparam set CA_ROTOR1_PX abc\n",
            "CA_ROTOR1_PX = 'abc': not a number",
        ),
        ("param set CA_ROTOR_COUNT 4\n", "rotor 2 collides with rotor 1"),  # all at the origin
    ],
)
def test_px4_bad_parameters_are_one_line_exit_2(tmp_path, text, needle, capsys):
    src = tmp_path / "p.params"
    src.write_text(text)
    assert px4_airframe.main([str(src), "--out", str(tmp_path / "o.toml")]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and not (tmp_path / "o.toml").exists()


def test_configerror_is_the_base_of_airframe_errors():
    assert issubclass(af.AirframeError, ConfigError) and issubclass(VehicleError, ConfigError)


def test_replace_keeps_every_field_and_reads_no_file(tmp_path):
    src = tmp_path / "frame.toml"
    src.write_text((af.AIRFRAME_DIR / "hexa_ppnnpn.toml").read_text())
    v = Vehicle(airframe=str(src))
    src.unlink()  # gone: re-validation must not need it
    w = dataclasses.replace(v, mass_kg=1.6)
    assert w.mass_kg == 1.6 and w.rotors == v.rotors and w.airframe == str(src)


def test_inline_rotors_fly_and_rotor_numbers_are_checked_against_them(tmp_path):
    rotors = "".join(
        f'[[vehicle.rotors]]\nazimuth_deg = {45 + 90 * k}.0\ndirection = "{d}"\n'
        for k, d in enumerate(["ccw", "cw", "ccw", "cw"])
    )
    s = load_scenario(_scenario(tmp_path, rotors))
    assert s.vehicle.n_rotors == 4 and s.vehicle.mav_type == "QUADROTOR"
    with pytest.raises(ScenarioError, match=r"faults\[0\].rotor = 5: must be 1..4"):
        load_scenario(_scenario(tmp_path, rotors + "[[faults]]\nt_s = 1.0\nrotor = 5\n"
                                "effectiveness = 0.0\n"))  # fmt: skip
