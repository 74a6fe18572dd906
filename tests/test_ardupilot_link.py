"""ArduPilot's JSON physics link without the binary: the servo datagram, the JSON line, the body
turn, the pwm -> u_bar ESC model, the motor map, the physics shell on real 127.0.0.1 sockets,
the ground station's geometry and the driver's bad-input exits."""

from __future__ import annotations

import json
import math
import os
import re
import socket
import stat
import tomllib
from types import SimpleNamespace

import numpy as np
import pytest

from hexftc.ardupilot import binary as apbin
from hexftc.ardupilot import flight as apf
from hexftc.ardupilot.driver import MOTOR_LOSS, REASONS, ardupilot_parameters
from hexftc.model import geodesy
from hexftc.model.rotation import euler_to_quat, quat_to_euler, quat_to_rot, rot_apply
from hexftc.model.vehicle import Vehicle
from hexftc.scenario import parse_scenario
from sitl.ardupilot import frames, json_link
from sitl.ardupilot.motors import MotorOutput
from sitl.ardupilot.physics import JsonPhysics, ground_plant

G = 9.80665


# -- the servo datagram ---------------------------------------------------------------------------
def test_servo_datagram_16_and_32_channels_round_trip():
    pwm16 = tuple(range(1000, 1016))
    raw = json_link.pack_servo(1200, 7, pwm16)
    assert len(raw) == 40 and raw[:2] == (18458).to_bytes(2, "little")
    p = json_link.parse_servo(raw)
    assert (p.frame_rate_hz, p.frame_count, p.pwm) == (1200, 7, pwm16)
    pwm32 = tuple(range(1100, 1132))
    raw = json_link.pack_servo(400, 2**32 - 1, pwm32)
    assert len(raw) == 72 and raw[:2] == (29569).to_bytes(2, "little")
    assert json_link.parse_servo(raw).pwm == pwm32


@pytest.mark.parametrize(
    "raw, why",
    [
        (b"\x1aH\x00", "too short"),
        ((1234).to_bytes(2, "little") + bytes(38), "magic 1234"),
        (json_link.pack_servo(1200, 1, [1000] * 16)[:-2], "expected 40"),
        (json_link.pack_servo(1200, 1, [1000] * 16) + b"\0\0", "expected 40"),
        (json_link.pack_servo(0, 1, [1000] * 16), "frame_rate 0"),
    ],
)
def test_bad_servo_datagrams_are_one_line_errors(raw, why):
    with pytest.raises(ValueError, match=why):
        json_link.parse_servo(raw)


# -- the JSON line --------------------------------------------------------------------------------
def _ardupilot_read(line: str, key: str):
    """What SIM_JSON.cpp's parser reads for `key`: the first occurrence of the name, the value
    right after `"key":` (vectors by sscanf "[%f, %f, %f]": comma then optional blanks)."""
    i = line.index(key)
    rest = line[i + len(key) + 2 :]  # skips `":`
    if rest.startswith("["):
        inner = rest[1 : rest.index("]")]
        return [float(x) for x in re.split(r",\s*", inner)]
    return float(re.match(r"[-+0-9.eE]+", rest).group(0))


def test_state_line_is_what_ardupilots_parser_reads():
    line = json_link.state_line(
        12.345678901234, (0.1, -0.2, 0.3), (0.5, -0.25, -9.8), (1.5, -2.5, -10.0),
        (0.01, 0.02, -0.03), (0.9, 0.1, -0.3, 0.3),
    ).decode()  # fmt: skip
    assert line.endswith("\n") and line.count("\n") == 1
    assert ": " not in line  # the parser reads the value right after the colon
    d = json.loads(line)
    assert d["no_time_sync"] == 1
    assert d["imu"]["accel_body"] == [0.5, -0.25, -9.8]
    assert _ardupilot_read(line, "timestamp") == 12.345678901234
    assert _ardupilot_read(line, "gyro") == [0.1, -0.2, 0.3]
    assert _ardupilot_read(line, "accel_body") == [0.5, -0.25, -9.8]
    assert _ardupilot_read(line, "position") == [1.5, -2.5, -10.0]
    assert _ardupilot_read(line, "velocity") == [0.01, 0.02, -0.03]
    assert _ardupilot_read(line, "quaternion") == [0.9, 0.1, -0.3, 0.3]
    # keys ArduPilot looks for that we do not send must not occur as substrings
    for absent in ("attitude", "latitude", "velocity_wind", "airspeed", "rng_1", "no_lockstep"):
        assert absent not in line


def test_state_line_of_a_plant_at_rest_reads_minus_g_level():
    sc = parse_scenario(
        {"name": "t", "duration_s": 1.0, "initial_position_ned_m": [3.0, -2.0, -10.0]}
    )
    p = ground_plant(sc)
    assert p.on_ground and p.state_tuple()[0:3] == (3.0, -2.0, 0.0)
    d = json.loads(json_link.plant_state_line(p.state_tuple(), p.specific_force_frd_m_s2,
                                              0.5, json_link.BodyTurn(-60.0)))  # fmt: skip
    np.testing.assert_allclose(d["imu"]["accel_body"], [0.0, 0.0, -G], atol=1e-9)
    assert d["position"] == [3.0, -2.0, 0.0]


@pytest.mark.parametrize("beta", [-60.0, 0.0, 30.0, 90.0, 180.0])
def test_body_turn_keeps_world_vectors_and_turns_the_heading(beta):
    turn = json_link.BodyTurn(beta)
    q = euler_to_quat(0.2, -0.3, 0.7)
    v = (0.3, -1.2, 2.0)
    q_ap, v_ap = turn.quaternion(q), turn.vector(v)
    np.testing.assert_allclose(rot_apply(quat_to_rot(q_ap), v_ap), rot_apply(quat_to_rot(q), v),
                               atol=1e-12)  # fmt: skip
    level = euler_to_quat(0.0, 0.0, 0.4)
    yaw_ap = quat_to_euler(turn.quaternion(level))[2]
    assert abs(math.remainder(yaw_ap - 0.4 - math.radians(beta), 2 * math.pi)) < 1e-12
    # our nose seen from ArduPilot's body: at -beta
    x = turn.vector((1.0, 0.0, 0.0))
    assert math.degrees(math.atan2(x[1], x[0])) == pytest.approx(math.remainder(-beta, 360))


# -- pwm -> u_bar ---------------------------------------------------------------------------------
def _ardupilot_pwm(thrust, e, spin_min=0.15, spin_max=0.95, pwm_min=1000.0, pwm_max=2000.0):
    """ArduCopter's output for a thrust demand (AP_Motors thrust linearisation, written from
    its description): invert t = (1 - e) s + e s^2, then spin range, then pwm range."""
    s = ((e - 1.0) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * thrust)) / (2.0 * e)
    return pwm_min + (pwm_max - pwm_min) * (spin_min + (spin_max - spin_min) * s)


def test_esc_model_makes_ardupilots_thrust_demand_the_plants_u_bar():
    v = Vehicle()
    out = MotorOutput.for_vehicle(v)
    e = out.parameters()["MOT_THST_EXPO"]
    assert e == pytest.approx((838 - 120) / (838 + 120), abs=1e-4)
    for t in np.linspace(0.0, 1.0, 21):
        assert out.u_bar(_ardupilot_pwm(t, e), 0) == pytest.approx(t, abs=1e-4)
    # below MOT_SPIN_MIN (ground idle, disarmed, no output) the rotor idles; above MAX: full
    for pwm in (0, 900, 1000, 1100, 1150):
        assert out.u_bar(pwm, 0) == 0.0
    assert out.u_bar(1950, 0) == 1.0 and out.u_bar(2100, 0) == 1.0
    assert out.pwm_for_u_bar(v.u_bar_hover) == pytest.approx(_ardupilot_pwm(v.u_bar_hover, e),
                                                             abs=0.1)  # fmt: skip


def test_esc_model_rotor_speed_is_linear_in_pwm():
    v = Vehicle()
    out = MotorOutput.for_vehicle(v)
    pwm = np.linspace(1150, 1950, 41)
    u = np.array([v.u_min[0] + (v.u_max[0] - v.u_min[0]) * out.u_bar(p, 0) for p in pwm])
    omega = np.sqrt(u)
    assert omega[0] == pytest.approx(120.0) and omega[-1] == pytest.approx(838.0)
    np.testing.assert_allclose(np.diff(omega, 2), 0.0, atol=1e-6)


def test_motor_output_refuses_inconsistent_settings():
    with pytest.raises(ValueError, match="SPIN"):
        MotorOutput((120.0,), (838.0,), spin_min=0.5, spin_max=0.4)
    with pytest.raises(ValueError, match="PWM"):
        MotorOutput((120.0,), (838.0,), pwm_min=2000, pwm_max=1000)
    with pytest.raises(ValueError, match="omega"):
        MotorOutput((900.0,), (838.0,))


# -- the motor map --------------------------------------------------------------------------------
def _layout(az_deg, spins, r=0.25):
    az = np.radians(az_deg)
    pos = np.stack([r * np.cos(az), r * np.sin(az), np.zeros(len(az))], axis=1)
    return SimpleNamespace(rotor_position_frd_m=pos, rotor_yaw_sign=np.array(spins, float))


def _moments_ap(motor_map, vehicle, command: str) -> np.ndarray:
    """(L, M, N) in ArduPilot's body axes when ArduCopter mixes a pure roll, pitch or yaw
    demand onto its motors (its factors: roll -sin(angle), pitch cos(angle), yaw the spin)
    and the map sends them to our rotors (the paper's B_nu_omega, our body axes)."""
    du = np.zeros(len(motor_map.rotor_of_motor))
    for k, (angle, yaw) in enumerate(motor_map.frame.motors):
        a = math.radians(angle)
        f = {"roll": -math.sin(a), "pitch": math.cos(a), "yaw": yaw}[command]
        du[motor_map.rotor_of_motor[k] - 1] = f
    nu = vehicle.B_nu_omega @ du
    assert abs(nu[0]) < 1e-12 * abs(vehicle.B_nu_omega[0]).sum()  # no net thrust change
    return np.array(json_link.BodyTurn(motor_map.yaw_offset_deg).vector(nu[1:4]))


def test_firefly_is_ardupilots_hexa_x_turned_by_minus_60_deg():
    v = Vehicle()
    m = frames.frame_for(v)
    assert (m.frame.name, m.frame.frame_class, m.frame.frame_type) == ("hexa_x", 2, 1)
    assert m.yaw_offset_deg == -60.0
    assert m.rotor_of_motor == (1, 4, 5, 2, 6, 3)
    assert m.motor_of_rotor == (1, 4, 6, 2, 3, 5)
    az, _, spin = frames.rotor_layout(v)
    for k, (angle, yaw) in enumerate(m.frame.motors):
        i = m.rotor_of_motor[k] - 1
        assert frames.wrap_deg(az[i] - angle - m.yaw_offset_deg) == pytest.approx(0, abs=1e-9)
        assert spin[i] == yaw


@pytest.mark.parametrize("command, axis", [("roll", 0), ("pitch", 1), ("yaw", 2)])
def test_ardupilots_mixing_through_the_map_gives_the_moment_it_asked_for(command, axis):
    v = Vehicle()
    m = frames.frame_for(v)
    mom = _moments_ap(m, v, command)
    assert mom[axis] > 0
    others = [mom[i] for i in range(3) if i != axis]
    assert max(abs(x) for x in others) < 1e-9 * abs(mom[axis])


def test_a_wrong_offset_or_spin_breaks_the_mixing():
    """The oracle above fails for a map that is not the right one (it can tell)."""
    v = Vehicle()
    m = frames.frame_for(v)
    wrong = frames.MotorMap(m.frame, 60.0, m.rotor_of_motor)  # right rotors, wrong axes
    assert _moments_ap(wrong, v, "roll")[1] != pytest.approx(0.0, abs=1e-6)
    swapped = frames.MotorMap(m.frame, m.yaw_offset_deg, (4, 1, 5, 2, 6, 3))
    assert _moments_ap(swapped, v, "roll")[0] <= 0 or _moments_ap(swapped, v, "yaw")[2] <= 0


@pytest.mark.parametrize("name", [f.name for f in frames.FRAMES])
def test_an_airframe_in_ardupilots_own_layout_maps_one_to_one(name):
    f = frames.FRAMES_BY_NAME[name]
    veh = _layout([a for a, _ in f.motors], [s for _, s in f.motors])
    m = frames.frame_for(veh, name)
    assert m.yaw_offset_deg == 0.0
    assert m.rotor_of_motor == tuple(range(1, f.n_motors + 1))


@pytest.mark.parametrize(
    "name, frame, offset, rotors",
    [
        ("firefly", "hexa_x", -60.0, (1, 4, 5, 2, 6, 3)),
        ("hexa_x_ardupilot", "hexa_x", 0.0, (1, 2, 3, 4, 5, 6)),  # ArduPilot's own layout
        ("quad_x", "quad_x", 0.0, (1, 3, 4, 2)),
        ("octo_x", "octa_x", 0.0, (1, 5, 2, 4, 8, 6, 7, 3)),
        ("hexa_ppnnpn", None, None, None),
        ("hexa_tilted", None, None, None),
        ("hexa_y6", None, None, None),
        ("octo_coax_x8", None, None, None),
    ],
)
def test_the_shipped_airframes_on_ardupilots_frames(name, frame, offset, rotors):
    v = Vehicle(airframe=name)
    if frame is None:
        with pytest.raises(frames.FrameError, match="no ArduPilot frame"):
            frames.frame_for(v)
        return
    m = frames.frame_for(v)
    assert (m.frame.name, m.yaw_offset_deg, m.rotor_of_motor) == (frame, offset, rotors)
    for command, axis in (("roll", 0), ("pitch", 1), ("yaw", 2)):
        mom = _moments_ap(m, v, command)
        assert mom[axis] > 0 and max(abs(mom[i]) for i in range(3) if i != axis) < 1e-9


def test_airframes_no_ardupilot_frame_fits_are_one_line_errors():
    with pytest.raises(frames.FrameError, match="no ArduPilot frame .* 6 rotors"):
        frames.frame_for(_layout([30, 90, 150, 210, 270, 330], [1, 1, -1, -1, 1, -1]))
    tilted = _layout([30, 90, 150, 210, 270, 330], [-1, 1, -1, 1, -1, 1])
    tilted.rotor_axis_frd = np.tile([0.1, 0.0, -0.99], (6, 1))
    with pytest.raises(frames.FrameError, match="tilted"):
        frames.frame_for(tilted)
    with pytest.raises(frames.FrameError, match="unknown"):
        frames.frame_for(Vehicle(), "hexa_h")
    five = _layout([0, 72, 144, 216, 288], [1, -1, 1, -1, 1])
    with pytest.raises(frames.FrameError, match="5 rotors"):
        frames.frame_for(five)


def test_parameters_follow_the_frame_and_the_esc_model():
    v = Vehicle()
    m = frames.frame_for(v)
    out = MotorOutput.for_vehicle(v)
    p = ardupilot_parameters(m, out, v)
    assert (p["FRAME_CLASS"], p["FRAME_TYPE"]) == (2, 1)
    assert p["MOT_THST_EXPO"] == pytest.approx(out.thrust_expo, abs=1e-4)
    assert p["MOT_THST_HOVER"] == pytest.approx(v.u_bar_hover, abs=1e-4)
    assert all(p[k] == val for k, val in MOTOR_LOSS.items())
    assert set(p) <= set(REASONS)  # every parameter has its reason
    quad = _layout([45, -135, -45, 135], [1, 1, -1, -1])
    quad.u_min, quad.u_max, quad.u_bar_hover = v.u_min[:4], v.u_max[:4], 0.5
    pq = ardupilot_parameters(frames.frame_for(quad), MotorOutput.for_vehicle(quad), quad)
    assert (pq["FRAME_CLASS"], pq["FRAME_TYPE"]) == (1, 1)
    assert not set(MOTOR_LOSS) & set(pq)  # ArduPilot's motor-loss handling needs 6+ motors


# -- the physics shell on 127.0.0.1 ---------------------------------------------------------------
def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_physics_answers_each_datagram_once_and_resends_on_a_repeat():
    fault = {"t_s": 0.01, "rotor": 3, "effectiveness": 0.25}
    sc = parse_scenario({"name": "t", "duration_s": 5.0, "faults": [fault]})
    plant = ground_plant(sc)
    m = frames.frame_for(plant.vehicle)
    out = MotorOutput.for_vehicle(plant.vehicle)
    port = _free_udp_port()
    phys = JsonPhysics(plant, m, out, port)
    phys.schedule_faults(sc.faults)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind(("127.0.0.1", 0))
    ap.settimeout(2.0)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        hover = out.pwm_for_u_bar(plant.vehicle.u_bar_hover)
        pwm = [int(round(hover))] * 6 + [0] * 10
        pwm[m.motor_of_rotor[2] - 1] = 1950  # rotor 3 (ArduPilot motor 6) full
        times = []
        for count in range(24):
            ap.sendto(json_link.pack_servo(1200, count, pwm), ("127.0.0.1", port))
            assert phys.exchange(2.0) == 1
            times.append(json.loads(ap.recv(4096))["timestamp"])
        np.testing.assert_allclose(np.diff(times), 1 / 1200, rtol=1e-9)
        assert phys.u_bar[2] == 1.0 and phys.u_bar[0] == pytest.approx(
            plant.vehicle.u_bar_hover, abs=2e-3
        )
        assert plant.effectiveness[2] == 0.25  # the scheduled fault, unknown to the sender
        t = plant.t_s
        ap.sendto(json_link.pack_servo(1200, 23, pwm), ("127.0.0.1", port))  # ArduPilot resends
        assert phys.exchange(2.0) == -1
        assert json.loads(ap.recv(4096))["timestamp"] == times[-1] and plant.t_s == t
        other.sendto(json_link.pack_servo(1200, 24, pwm), ("127.0.0.1", port))  # not its peer
        assert phys.exchange(2.0) == -1 and plant.t_s == t
        ap.sendto(b"junk", ("127.0.0.1", port))
        assert phys.exchange(2.0) == -1
        assert phys.exchange(0.05) == 0
        assert phys.stats == {"frames": 24, "resent": 1, "foreign": 1, "bad": 1}
    finally:
        phys.close()
        ap.close()
        other.close()


# -- ground station geometry ----------------------------------------------------------------------
def test_flat_earth_targets_invert_and_differ_from_wgs84_by_under_0_2_percent():
    """ArduPilot's SITL places our NED position on its spherical flat earth (R = 6378100 m);
    the WGS-84 ellipsoid's north radius at 47 deg is ~0.16 % shorter: 1.6 cm at 10 m. Targets
    use ArduPilot's formula, so they land where its GPS says the vehicle is."""
    lat0, lon0 = 47.397742, 8.545594
    for dn, de in ((10.0, 0.0), (0.0, 10.0), (-7.5, 12.0), (250.0, -300.0)):
        lat, lon = apf.offset_lat_lon(lat0, lon0, dn, de)
        n, e = apf.ned_of_lat_lon(lat0, lon0, lat, lon)
        assert (n, e) == (pytest.approx(dn, abs=1e-6), pytest.approx(de, abs=1e-6))
        n_w, e_w, _ = geodesy.lla_to_ned(lat, lon, 488.0, lat0, lon0, 488.0)
        assert math.hypot(n_w - dn, e_w - de) < 0.002 * math.hypot(dn, de)


def test_version_number_of_autopilot_version():
    assert apf.version_tuple((4 << 24) | (7 << 16) | (0 << 8) | 0) == (4, 7, 0)


# -- the binary -----------------------------------------------------------------------------------
def test_binary_lookup_order_and_errors(tmp_path, monkeypatch):
    fake = tmp_path / "copter-sitl"  # any name; not run as "arducopter" (not a pair test)
    fake.write_text("#!/bin/sh\n")
    monkeypatch.delenv(apbin.ENV_BINARY, raising=False)
    monkeypatch.setattr(apbin, "SHARED_BINARY", tmp_path / "nowhere")
    with pytest.raises(apbin.ArduPilotError, match="HEXFTC_ARDUCOPTER"):
        apbin.find_binary(None)
    with pytest.raises(apbin.ArduPilotError, match="not executable"):
        apbin.find_binary(str(fake))
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    assert apbin.find_binary(str(fake)) == fake.resolve()
    monkeypatch.setenv(apbin.ENV_BINARY, str(tmp_path / "missing"))
    with pytest.raises(apbin.ArduPilotError, match="HEXFTC_ARDUCOPTER = .*no such file"):
        apbin.find_binary(None)
    assert apbin.find_binary(str(fake)) == fake.resolve()  # --arducopter wins
    with pytest.raises(apbin.ArduPilotError, match="copter.parm"):
        apbin.find_params(fake.resolve())
    (tmp_path / "params").mkdir()
    (tmp_path / "params" / "copter.parm").write_text("FRAME_CLASS 1\n")
    assert apbin.find_params(fake.resolve()) == (tmp_path / "params").resolve()
    clone = tmp_path / "ardupilot"
    (clone / "build" / "sitl" / "bin").mkdir(parents=True)
    (clone / "Tools" / "autotest" / "default_params").mkdir(parents=True)
    (clone / "Tools" / "autotest" / "default_params" / "copter.parm").write_text("")
    b = clone / "build" / "sitl" / "bin" / "arducopter"
    assert apbin.find_params(b) == (clone / "Tools" / "autotest" / "default_params").resolve()
    with pytest.raises(apbin.ArduPilotError, match="not an ArduPilot SITL binary"):
        apbin.probe(fake)


def test_command_line_keeps_mavlink_on_loopback(tmp_path):
    home = (47.0, 8.0, 488.0)
    cmd = apbin.command(tmp_path / "arducopter", ["a.parm", "b.parm"], 3, 14600, home, -60.0)
    args = dict(zip(cmd[1::2], cmd[2::2], strict=False))
    assert args["--model"] == "JSON:127.0.0.1"
    assert args["--serial0"] == "udpclient:127.0.0.1:14600"
    assert args["--serial1"] == args["--serial2"] == "none"  # no TCP listeners
    assert args["-I"] == "3" and args["--defaults"] == "a.parm,b.parm"
    assert not any(s.startswith("tcp") for s in cmd)
    assert args["--home"].endswith(",300.00")


def test_parameter_file_has_each_reason(tmp_path):
    p = apbin.write_parm(tmp_path / "x.parm", {"A_B": 1.0, "C": 0.25}, {"A_B": "why"})
    assert p.read_text().splitlines()[1:] == ["# why", "A_B 1", "C 0.25"]


@pytest.mark.parametrize(
    "extra, why",
    [
        (["--arducopter", "/nonexistent/arducopter"], "no such file"),
        (["--arducopter", "/bin/true"], "not an ArduPilot SITL binary"),
        (["--instance", "500"], "--instance 500: must be 0..99"),
    ],
)
def test_driver_bad_input_is_one_line_exit_2(tmp_path, capsys, extra, why, monkeypatch):
    from hexftc.cli import main

    monkeypatch.setenv(apbin.ENV_BINARY, "/bin/true")
    scen = os.path.join(os.path.dirname(__file__), "..", "sitl", "scenarios", "hover.toml")
    rc = main(["ardupilot", scen, "--out", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and why in err[0], err


# -- the campaign axis ----------------------------------------------------------------------------
def test_campaign_cases_flown_by_arducopter(tmp_path):
    from hexftc.campaign.cases import generate_cases
    from hexftc.campaign.spec import load_spec

    root = os.path.join(os.path.dirname(__file__), "..")
    spec = load_spec(os.path.join(root, "sitl", "campaigns", "arducopter.toml"))
    cases = generate_cases(spec)
    ap = [c for c in cases if c.inputs["estimator"] == "arducopter"]
    assert len(cases) == 144 and len(ap) == 48
    c = next(c for c in ap if c.inputs["rotors"] == "3" and c.inputs["step_north_m"] == 5.0)
    assert c.toml.startswith("# A campaign case (hexftc campaign); fly it: hexftc ardupilot ")
    assert "estimator_mode" not in c.toml and "arducopter" in c.case_id
    sc = parse_scenario(tomllib.loads(c.toml), name=c.case_id)
    assert [(f.t_s, f.rotor, f.effectiveness) for f in sc.faults] == [
        (10.0, 3, c.inputs["effectiveness"])
    ]
    assert sc.command_at(10.0).position_ned_m == (5.0, 0.0, -10.0)
    twin = next(x for x in cases if x.inputs == {**c.inputs, "estimator": "adaptive"})
    a, b = tomllib.loads(c.toml), tomllib.loads(twin.toml)
    assert b["controller"].pop("estimator_mode") == "adaptive"
    for d in (a, b):
        del d["name"], d["description"]
    assert a == b  # the scenario the paper's controller flies; only who flies it differs


def test_campaign_without_an_arducopter_binary_is_one_line_exit_2(tmp_path, capsys, monkeypatch):
    from hexftc.campaign.command import run_campaign

    monkeypatch.delenv(apbin.ENV_BINARY, raising=False)
    monkeypatch.setattr(apbin, "SHARED_BINARY", tmp_path / "nowhere")
    root = os.path.join(os.path.dirname(__file__), "..")
    rc = run_campaign(os.path.join(root, "sitl", "campaigns", "arducopter.toml"), tmp_path / "o")
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "estimator arducopter: no ArduCopter SITL binary" in err[0]


@pytest.mark.pair
@pytest.mark.slow
def test_physics_alone_serves_a_stand_in_and_stops_on_sigterm(tmp_path):
    """`hexftc ardupilot-physics` (for an arducopter started by someone else): a real process
    on 127.0.0.1:9002 + 10 N answering a stand-in's datagrams; SIGTERM stops it (143)."""
    import signal
    import subprocess
    import sys
    import time

    root = os.path.join(os.path.dirname(__file__), "..")
    n = next(k for k in range(30, 99) if _port_is_free(9002 + 10 * k))
    scen = os.path.join(root, "sitl", "scenarios", "rotor_fail.toml")
    cmd = [sys.executable, "-m", "hexftc.cli", "ardupilot-physics", scen, "--instance", str(n)]
    p = subprocess.Popen(cmd, cwd=root, stderr=subprocess.PIPE, text=True)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.settimeout(0.5)
    try:
        first = None
        for count in range(400):  # until it listens (imports), then 0.25 s of physics
            ap.sendto(json_link.pack_servo(1200, count, [1000] * 16), ("127.0.0.1", 9002 + 10 * n))
            try:
                d = json.loads(ap.recv(4096))
            except TimeoutError:
                assert p.poll() is None, p.stderr.read()
                continue
            first = d["timestamp"] if first is None else first
            if d["timestamp"] - first > 0.25:
                break
        np.testing.assert_allclose(d["imu"]["accel_body"], [0, 0, -G], atol=1e-9)  # on the ground
        time.sleep(0.2)
        p.send_signal(signal.SIGTERM)
        assert p.wait(20) == 143
        err = p.stderr.read()
        assert "frame hexa_x" in err and "'frames': " in err
    finally:
        ap.close()
        if p.poll() is None:
            p.kill()
            p.wait()


def _port_is_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()
