"""The 3 ms controller step: bad input handling, configuration, rotation helper."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexftc.control.controller import Controller, ControllerConfig, ControllerConfigError
from hexftc.model.rotation import euler_to_quat, euler_to_rot, quat_to_rot
from hexftc.model.sensing import AttitudeSample, GpsSample, ImuSample

HOME = (47.397742, 8.545594, 488.0)


def _hover_samples(k: int):
    t = k * 3000
    imu = ImuSample(t, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0))
    att = AttitudeSample(t, 0.0, 0.0, 0.0)
    gps = GpsSample(t, HOME[0], HOME[1], HOME[2] + 10.0, (0.0, 0.0, 0.0)) if k % 33 == 0 else None
    return imu, att, gps


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", ["accel", "gyro", "roll", "yaw"])
def test_nonfinite_sample_keeps_last_command(bad, field):
    c = Controller(home_lla=HOME)
    for k in range(100):
        u_good = c.step(*_hover_samples(k))
    imu, att, gps = _hover_samples(100)
    if field == "accel":
        imu = ImuSample(imu.time_us, (0.0, bad, -9.8), imu.gyro_frd_rad_s)
    elif field == "gyro":
        imu = ImuSample(imu.time_us, imu.accel_frd_m_s2, (bad, 0.0, 0.0))
    else:
        att = AttitudeSample(att.time_us, bad if field == "roll" else 0.0, 0.0,
                             bad if field == "yaw" else 0.0)  # fmt: skip
    u = c.step(imu, att, gps)
    assert c.rejected_inputs == 1
    assert np.array_equal(u, u_good)
    # and the filters were not poisoned: the next good sample gives a finite command
    u = c.step(*_hover_samples(101))
    assert np.all(np.isfinite(u)) and np.all((u >= 0) & (u <= 1))
    assert np.all(np.isfinite(c.lam_hat))


def test_hover_from_measurements_commands_hover():
    c = Controller(home_lla=HOME)
    for k in range(1000):
        u = c.step(*_hover_samples(k))
    assert np.allclose(u, c.vehicle.u_bar_hover, atol=0.02)
    assert np.allclose(c.x_d, (0.0, 0.0, -10.0), atol=0.05)


@pytest.mark.parametrize(
    "overrides, needle",
    [
        ({"alocator": "wls"}, "controller.alocator"),
        ({"allocator": "magic"}, "'magic'"),
        ({"nss": 1}, "controller.nss = 1"),
        ({"position": {"K_x": [1, 2]}}, "controller.position.K_x"),
        ({"attitude": {"K_omega": "fast"}}, "controller.attitude.K_omega"),
        ({"attitude": {"spin_lag_T_s": math.nan}}, "controller.attitude.spin_lag_T_s"),
        ({"dt_s": 0.5}, "controller.dt_s = 0.5"),
        ({"estimator": {"nope": 1}}, "nope"),
    ],
)
def test_config_errors_name_the_field(overrides, needle):
    with pytest.raises(ControllerConfigError) as e:
        ControllerConfig.from_overrides(overrides)
    assert needle in str(e.value)


def test_config_overrides_apply():
    cfg = ControllerConfig.from_overrides(
        {"allocator": "paper", "nss": False, "position": {"K_x": [1, 1, 2]}}
    )
    assert cfg.allocator == "paper" and cfg.nss is False and cfg.position.K_x == (1.0, 1.0, 2.0)


def test_euler_to_rot_equals_quaternion_path():
    rng = np.random.default_rng(1)
    for _ in range(200):
        e = rng.uniform(-3.0, 3.0, 3) * (1.0, 0.5, 1.0)
        assert np.allclose(euler_to_rot(*e), quat_to_rot(euler_to_quat(*e)), atol=1e-14)


@pytest.mark.parametrize("sub", ["launch", "plant", "companion", "sim"])
@pytest.mark.parametrize(
    "bad",
    [["--seed", "-1"], ["--port-base", "80"], ["--duration", "nan"], ["--allocator", "magic"]],
)
def test_cli_refuses_bad_flags_with_a_message(sub, bad, capsys):
    from hexftc.cli import main

    args = [sub] + (["sitl/scenarios/hover.toml"] if sub == "sim" else []) + ["--out", "/tmp/x"]
    if sub == "companion":
        args = [sub]
    if (sub, bad[0]) in {("companion", "--seed"), ("companion", "--duration"),
                         ("plant", "--allocator"), ("sim", "--port-base")}:  # fmt: skip
        pytest.skip("flag not offered by this sub-command")
    if sub == "plant":
        args = [sub]
    with pytest.raises(SystemExit) as e:
        main(args + bad)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert bad[0] in err and bad[1] in err


def _rotor_fail_inputs(n: int):
    """Sensor samples of a closed-loop hover in which rotor 1 fails at 1.5 s (seed 3)."""
    from hexftc import sim
    from hexftc.scenario import load_scenario

    sc = load_scenario("sitl/scenarios/rotor_fail.toml")
    ctrl = sim.build_controller(sc, {"shadow_estimator": False})
    plant, sensors = sim.build_plant(sc, seed=3)
    samples = []
    for k in range(n):
        if k == 500:
            plant.set_effectiveness(1, 0.0)
        s = sensors.sample(plant, k * 3000)
        samples.append(s)
        plant.step(ctrl.step(*s), 0.003)
    return sc, samples


def test_command_then_learn_equals_step_and_learn_is_caught_up():
    """The companion's order (command, send, learn) and a caller that never calls learn fly
    the numbers of `step`; lam_hat moves only in learn."""
    from hexftc import sim

    sc, samples = _rotor_fail_inputs(1200)
    a, b, c = (sim.build_controller(sc, {"shadow_estimator": False}) for _ in range(3))
    moved = False
    for k, s in enumerate(samples):
        ua = a.step(*s)
        lam_before = b.lam_hat
        ub = b.command(*s)
        assert np.array_equal(b.lam_hat, lam_before), k  # command does not learn
        b.learn()
        uc = c.command(*s)  # learn() left to the next command
        assert np.array_equal(ua, ub) and np.array_equal(ua, uc), k
        assert np.array_equal(a.lam_hat, b.lam_hat)
        if k > 600 and not np.array_equal(lam_before, b.lam_hat):
            moved = True
    assert moved  # the failure was being learnt
    assert a.lam_hat[0] < 0.5 and b.learn_time_us > 0.0
    b.learn()  # nothing pending: no-op
    assert np.array_equal(a.lam_hat, b.lam_hat)


def test_warm_up_changes_nothing_of_the_run():
    from hexftc import sim
    from hexftc.model import jit
    from hexftc.scenario import load_scenario

    sc = load_scenario("sitl/scenarios/rotor_fail.toml")
    enabled = jit.ENABLED
    tr1, s1 = sim.run(sc, duration_s=2.0, progress=False, warm=True)
    assert jit.ENABLED == enabled
    tr2, s2 = sim.run(sc, duration_s=2.0, progress=False, warm=False)
    for key in ("pos_true_ned_m", "u_bar_applied", "lam_hat", "lam_hat_no_nss"):
        assert np.array_equal(tr1[key], tr2[key], equal_nan=True), key
    assert s2["warm_up_s"] == 0.0 and (s1["warm_up_s"] > 0.0) == jit.use_jit()


def test_trace_lists_and_detected_flags_equal_the_array_outputs():
    """The list readers the trace row and the companion use every period give the values of
    `lam_hat`, `u_bar`, `nu_alloc` and `detected` (through a rotor failure being detected)."""
    from hexftc import sim

    sc, samples = _rotor_fail_inputs(1200)
    ctrl = sim.build_controller(sc, {"shadow_estimator": False})
    seen = set()
    for s in samples:
        ctrl.step(*s)
        lam, u, nu = ctrl.trace_lists()
        assert lam == ctrl.lam_hat.tolist() and u == ctrl.u_bar.tolist()
        # the allocator's own checked nu_achieved, the threshold on the array: independent
        assert nu == ctrl.allocator.nu_achieved(ctrl.u_bar, ctrl.lam_hat).tolist()
        assert nu == ctrl.nu_alloc.tolist()
        flags = ctrl.detected_flags()
        lam_TH = ctrl.cfg.estimator.lambda_TH
        assert flags == tuple((ctrl.lam_hat < lam_TH).tolist()) == tuple(ctrl.detected.tolist())
        seen.add(flags[0])
    assert seen == {False, True}  # rotor 1's flag went up
