"""IMU faults in closed loop (`hexftc sim`: the real plant, sensors and controller): a stuck and
a biased IMU 0 in hover are detected, reported and flown around on IMU 1 within 1 m of the
clean flight of the same seed; both IMUs faulty land; nothing false over the shipped scenarios
and the paper's flight; a healthy second IMU changes no number of a flight. The vote on
synthetic samples: tests/test_imu_vote.py; through the MAVLink pair:
tests/test_imu_vote_mavlink.py."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from helpers import SCEN

from hexftc import sim
from hexftc.scenario import parse_scenario

pytestmark = pytest.mark.slow
HOVER = tomllib.loads((SCEN / "hover.toml").read_text())
T0 = 8.0  # the fault's start (s), for 8 s, in the 20 s hover 10 m above home


def _fly(faults=(), **over):
    data = {**HOVER, "sensor_faults": list(faults), **over}
    return sim.run(parse_scenario(data, source="test"), progress=False)


@pytest.fixture(scope="module")
def clean():
    return _fly()


def _imu_events(s):
    return [e for e in s["failsafes"] if e["kind"].startswith("imu")]


def _deviation(tr, ref):
    """Largest distance and altitude difference of the true positions (m), whole flight."""
    n = min(len(tr["t_s"]), len(ref["t_s"]))
    d = tr["pos_true_ned_m"][:n] - ref["pos_true_ned_m"][:n]
    return float(np.max(np.linalg.norm(d, axis=1))), float(np.max(np.abs(d[:, 2])))


FAULTS = {
    "stuck": ({"kind": "freeze"}, "IMU 0 stale: flying IMU 1", 0.07),
    "gyro_bias_0.5_xz": (
        {"kind": "glitch", "gyro_offset_frd_rad_s": [0.5, 0.0, 0.5]},
        "IMU 0 gyro vote: flying IMU 1",
        0.15,
    ),
    "accel_offset_2": (
        {"kind": "glitch", "accel_offset_frd_m_s2": [0.0, 2.0, 0.0]},
        "IMU 0 accel vote: flying IMU 1",
        0.8,
    ),
}


@pytest.mark.parametrize("name", list(FAULTS))
def test_a_faulty_imu_0_in_hover_is_detected_reported_and_flown_around(clean, name):
    """Before the vote (main at 9b08d6c, one IMU): stuck -> crash at 10.0 s; the gyro bias
    0.97 m off the clean flight. Measured with the vote: detected after 0.058 s / 0.103 s /
    0.505 s, 0.28 / 0.25 / 0.33 m off (IMU 1's own noise flies a slightly other flight)."""
    fault, detail, detect_s = FAULTS[name]
    tr, s = _fly([{"t_s": T0, "sensor": "imu", "duration_s": 8.0, **fault}])
    assert not s["crashed"]
    (w,) = s["sensor_faults"]
    assert (w["sensor"], w["instance"], w["t0_s"], w["t1_s"]) == ("imu", 0, T0, T0 + 8.0)
    assert w["report"] == detail and 0.0 < w["reported_after_s"] < detect_s
    ev = _imu_events(s)
    assert ev[0]["detail"] == detail and ev[0]["kind"] == "imu_failed"
    assert [e["kind"] for e in ev if e["kind"] == "imu_land"] == []  # flown on IMU 1, no land
    crit = [e for e in s["event_log"] if e.get("kind") == "imu_failed"]
    assert crit[0]["severity"] == "critical" and crit[0]["imu"] == 0
    dist, alt = _deviation(tr, clean[0])
    assert dist < 1.0 and alt < 1.0, (dist, alt)
    assert s["navigation"]["landed_t_s"] is None


def test_a_stuck_imu_1_is_reported_and_changes_nothing(clean):
    """IMU 0 stays flown: the flight is the clean one bit for bit."""
    tr, s = _fly([{"t_s": T0, "sensor": "imu", "instance": 1, "kind": "freeze"}])
    (e,) = _imu_events(s)
    assert e["detail"] == "IMU 1 stale: flying IMU 0"
    assert s["sensor_faults"][0]["reported_after_s"] < 0.07
    for k in ("pos_true_ned_m", "u_bar_cmd", "lam_hat", "gyro_rad_s"):
        np.testing.assert_array_equal(tr[k], clean[0][k], err_msg=k)


@pytest.mark.parametrize(
    "faults, land",
    [
        (  # IMU 0 stuck, then IMU 1 biased: the best guess is IMU 1 corrected by the AHRS
            [{"t_s": T0, "sensor": "imu", "kind": "freeze"},
             {"t_s": 12.0, "sensor": "imu", "instance": 1, "kind": "glitch",
              "gyro_offset_frd_rad_s": [0.5, 0.0, 0.5]}],
            "both IMUs failed: landing on IMU 1",
        ),
        (  # both stuck at once: no live IMU, the AHRS rate
            [{"t_s": T0, "sensor": "imu", "kind": "freeze"},
             {"t_s": T0, "sensor": "imu", "instance": 1, "kind": "freeze"}],
            "no live IMU: landing on AHRS rates",
        ),
    ],
    ids=["stuck_then_biased", "both_stuck"],
)  # fmt: skip
def test_both_imus_faulty_is_said_and_the_vehicle_lands(faults, land):
    tr, s = _fly(faults, duration_s=36.0)
    assert not s["crashed"]
    ev = _imu_events(s)
    lands = [e for e in ev if e["kind"] == "imu_land"]
    assert [e["detail"] for e in lands] == [land]
    crit = [e for e in s["event_log"] if e.get("kind") == "imu_land"]
    assert crit[0]["severity"] == "critical"
    t_land = lands[0]["t_s"]
    assert t_land - max(f["t_s"] for f in faults) < 1.0  # measured 0.55 s / 0.058 s
    landed = s["navigation"]["landed_t_s"]
    assert landed is not None and landed > t_land  # motors off on the ground
    t, p, v = tr["t_s"], tr["pos_true_ned_m"], tr["vel_true_ned_m_s"]
    k = int(np.argmax(p[:, 2] >= -0.01))  # touchdown
    assert k > 0 and v[k - 1, 2] < 1.0, v[k - 1]  # measured 0.68 / 0.75 m/s
    assert np.hypot(p[k, 0], p[k, 1]) < 1.5  # where it hovered; measured 0.50 m
    assert np.all(tr["u_bar_cmd"][t >= landed + 0.01] == 0.0)


def _shipped():
    return sorted(p.name for p in SCEN.glob("*.toml"))


@pytest.mark.parametrize("name", _shipped())
def test_no_false_alarm_over_the_shipped_scenarios(shipped_flight, name):
    """The paper's flight included: the total failure of rotor 3 and the fast yaw spin after
    it (95 deg/s). Measured maxima over them: RMS gyro difference 0.0067 rad/s (threshold
    0.1), accelerometer difference 0.17 m/s^2 (1.0), gyro against the AHRS 0.039 rad/s (0.1),
    accelerometer against GPS velocity 0.69 m/s^2 (1.0, on the ground); no accumulator left 0."""
    tr, s = shipped_flight(name)
    assert _imu_events(s) == []
    assert not any(e["kind"].startswith("imu") for e in s.get("event_log", ()))


def test_a_healthy_second_imu_changes_no_number_of_a_flight(clean):
    """IMU 0 is flown as it is while healthy: one IMU, two IMUs, the vote off all fly the same
    flight bit for bit (the independent oracle of `hexftc sim` paper = the pre-vote trace)."""
    for over in ({"sensors": {"imu_count": 1}}, {"controller": {"imu_vote": {"enabled": False}}}):
        tr, s = _fly(**over)
        assert _imu_events(s) == []
        for k in clean[0]:
            if k not in ("controller_step_us", "provenance_json"):
                np.testing.assert_array_equal(tr[k], clean[0][k], err_msg=f"{over}: {k}")
