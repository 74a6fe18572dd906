"""Compiled plant step (numba) against the same source under CPython: same numbers, same events.

`Plant.step` calls one kernel source (`_step`, then `_run` to resume) in both modes: all of a
step's substeps in one call in the air, in still air and in wind (the Dryden cores of
sitl/wind.py run inside the kernel); stopping at a substep that touches the ground or changes
the tilt state (finished in Python). Every comparison here is exact: the kernels do the same IEEE
operations in the same order (no fastmath; the wind's exp, expm1 and pow are libm's on both
paths).
"""

from __future__ import annotations

import dataclasses
import math

import helpers
import numpy as np
import pytest

pytest.importorskip("numba")

from hexftc.model import jit  # noqa: E402
from hexftc.model.vehicle import Vehicle  # noqa: E402
from sitl import plant as plant_mod  # noqa: E402
from sitl.plant import Plant  # noqa: E402

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="numba off (HEXFTC_JIT=0)")

FULL_J = [[0.035, 0.001, -0.002], [0.001, 0.046, 0.003], [-0.002, 0.003, 0.098]]


def _pair(monkeypatch, **kw) -> tuple[Plant, Plant]:
    """(pure, compiled) plants built from the same arguments."""
    monkeypatch.setattr(jit, "ENABLED", False)
    pure = Plant(**kw)
    monkeypatch.setattr(jit, "ENABLED", True)
    fast = Plant(**kw)
    assert pure._kernels == plant_mod._PURE and fast._kernels == plant_mod._COMPILED
    assert isinstance(pure._W, list) and isinstance(fast._W, np.ndarray)
    return pure, fast


def _bits(values) -> list[int]:
    """The float64 bit patterns (distinguishes -0.0 from 0.0; NaN never equal to a number)."""
    return np.asarray(values, dtype=np.float64).view(np.int64).tolist()


def _outputs(p: Plant) -> list[float]:
    """Everything the plant exposes, as floats (the cached end-state outputs included)."""
    st = p.state
    return [
        p.t_s,
        *p.state_tuple(),
        *p.trace_tuple(),
        *p.specific_force_frd_m_s2,
        *p.omega_dot_body_rad_s2,
        *p.u_true,
        *st.rotor_speed_rad_s,
        *p.nu_true,
        *p.wind_ned_m_s,
        float(p.on_ground),
        float(p.crashed),
    ]


def _assert_same(pure: Plant, fast: Plant, where: str) -> None:
    a, b = _outputs(pure), _outputs(fast)
    # the float64 bytes: equal exactly when _bits(a) == _bits(b) (one conversion, no int lists)
    if np.asarray(a, dtype=np.float64).tobytes() != np.asarray(b, dtype=np.float64).tobytes():
        i = next(i for i, (x, y) in enumerate(zip(_bits(a), _bits(b), strict=True)) if x != y)
        pytest.fail(f"{where}: output {i} pure {a[i]!r} != compiled {b[i]!r}")
    assert pure.events == fast.events, where
    assert all(type(x) is float for x in fast.trace_tuple())
    assert all(type(x) is float for x in fast.state_tuple())


def _count_kernel(p: Plant) -> dict:
    """Wrap the plant's kernels to count calls: {("step" | "run", substeps left, done): calls}."""
    step, run, outputs = p._kernels
    counts = {}

    def counted(name, kern, m_arg):
        def call(*args):
            k = kern(*args)
            key = (name, args[m_arg], k)
            counts[key] = counts.get(key, 0) + 1
            return k

        return call

    p._kernels = (counted("step", step, 5), counted("run", run, 4), outputs)
    return counts


def _calls(counts, name=None, stopped=None) -> int:
    """Number of kernel calls (of `name`; that stopped early, or ran all substeps left)."""
    return sum(
        v for (nm, m, k), v in counts.items()
        if (name is None or nm == name) and (stopped is None or (k < m) == stopped)
    )  # fmt: skip


def _fly(pure, fast, commands, dts, faults=None, check_every=1, stabilise=False, vz_ref=None):
    """Step both plants with the same commands (varying input types), compare after each step.

    stabilise: add a PD attitude / altitude loop on the (pure) plant's state to the commands, so
    that the random commands fly a level, realistic path instead of tumbling; vz_ref (one per
    step, None for no loop) the PD's vertical speed reference instead of holding z = -500 m.
    """
    faults = faults or {}
    for k, (u, dt) in enumerate(zip(commands, dts, strict=True)):
        if stabilise or (vz_ref is not None and vz_ref[k] is not None):
            u = np.clip(u - u_bar_pd(pure, None if vz_ref is None else vz_ref[k]), -0.1, 1.1)
        for rotor, value in faults.get(k, ()):
            pure.set_effectiveness(rotor, value)
            fast.set_effectiveness(rotor, value)
        kind = k % 4
        if kind == 1:
            u_in = u.tolist()  # list
        elif kind == 2:
            u_in = np.repeat(u, 2)[::2]  # non-contiguous float64 view
        elif kind == 3:
            u_in = u.astype(np.float32)  # converted through the list path
        else:
            u_in = u  # the controller's float64 (6,) array
        pure.step(u_in, dt)
        fast.step(u_in, dt)
        if k % check_every == 0:
            _assert_same(pure, fast, f"step {k}")
    _assert_same(pure, fast, "end")


def u_bar_pd(p: Plant, vz_ref: float | None = None) -> np.ndarray:
    """Command correction of a PD loop on roll, pitch, yaw rate and altitude (z = -500 m), or
    on the vertical speed vz_ref (m/s, NED: > 0 descends) when given."""
    veh = p.vehicle
    j_scale, B_pinv, u_span = _pd_constants(veh)
    _, _, z, _, _, vz, qw, qx, qy, qz, wx, wy, wz = p.state_tuple()
    # small-angle attitude error from the quaternion vector part, PD to body moments (N m)
    M = np.array([-2.0 * qx * 0.8 - 0.15 * wx, -2.0 * qy * 0.8 - 0.15 * wy, -0.05 * wz])
    M *= j_scale  # the Firefly's gains, scaled by the inertia
    if vz_ref is None:
        dT = veh.mass_kg * (2.0 * (z + 500.0) + 2.0 * vz)  # N, NED z down
    else:
        dT = veh.mass_kg * 3.0 * (vz - vz_ref)
    du = B_pinv @ np.array([dT, *M])  # (rad/s)^2
    return -du / u_span


_FIREFLY_J_DIAG = np.diag(Vehicle().J)
_PD_CONSTANTS: dict[int, tuple] = {}  # id(vehicle): (vehicle, its constants), kept alive


def _pd_constants(veh: Vehicle) -> tuple:
    """u_bar_pd's factors that depend on the vehicle alone, computed once per vehicle object
    (its derived matrices are fixed at construction; the same operations on the same arrays as
    per call, so the same bits): the inertia scale diag(J) / diag(J_Firefly), the pseudo-inverse
    of B_nu_omega and u_max - u_min."""
    c = _PD_CONSTANTS.get(id(veh))
    if c is None or c[0] is not veh:
        scale = np.diag(veh.J) / _FIREFLY_J_DIAG
        c = _PD_CONSTANTS[id(veh)] = (
            veh,
            scale,
            np.linalg.pinv(veh.B_nu_omega),
            veh.u_max - veh.u_min,
        )
    return c[1:]


def _random_commands(rng, u0, n, sigma=0.08):
    """n commands about u0 (a number: six rotors; else one per rotor)."""
    u0 = np.full(6, u0) if np.ndim(u0) == 0 else np.asarray(u0, dtype=float)
    return [np.clip(u0 + sigma * rng.standard_normal(len(u0)), -0.1, 1.1) for _ in range(n)]


def _dts(n):
    return [0.0025 if k % 37 == 0 else 0.001 if k % 53 == 0 else 0.0047 if k % 71 == 0 else 0.003
            for k in range(n)]  # fmt: skip


# -- single kernels: numba-compiled cores equal CPython on the same inputs ---------------------
def odd_vehicle() -> Vehicle:
    """The plant's general path with everything per rotor: canted axes (hexa_tilted), a rotor
    with its own k_T and k_M, a hub below the body plane, two rotors with their own motor time
    constants (three motor groups), full inertia."""
    rotors = list(Vehicle(airframe="hexa_tilted").rotors)
    rotors[0] = dataclasses.replace(rotors[0], T_act_s=0.05)
    rotors[1] = dataclasses.replace(rotors[1], k_T_N_s2=9.5e-6, k_M_m=0.02)
    rotors[3] = dataclasses.replace(rotors[3], T_act_s=0.12)
    rotors[4] = dataclasses.replace(rotors[4], z_m=0.05)
    return Vehicle.from_overrides(
        {"airframe": "hexa_tilted", "rotors": rotors, "inertia_kg_m2": FULL_J}
    )


@pytest.mark.slow
@pytest.mark.parametrize("vehicle", ["firefly", "odd", "octo_x"])
def test_compiled_cores_equal_the_python_cores_on_random_inputs(vehicle):
    rng = np.random.default_rng(11)
    veh = {
        "firefly": Vehicle.from_overrides({"inertia_kg_m2": FULL_J}),
        "odd": odd_vehicle(),
        "octo_x": Vehicle(airframe="octo_x"),
    }[vehicle]
    n, Wl = veh.n_rotors, plant_mod._W
    K = np.array(plant_mod._rigid_constants(veh))
    P = Plant(veh, initial_position_ned_m=(0.0, 0.0, -50.0))._P
    P = np.array(P, dtype=float)
    ns = plant_mod._STEP_J.py_func.__globals__  # the compiled twins (called from Python here)
    rk4_j, deriv_j, sums_j, drag_j, gdrag_j, sf_j = (
        helpers.cached_standalone(ns[f])
        for f in ("_rk4_core", "_deriv_core", "_sums_core", "_drag_core", "_gdrag_core",
                  "_specific_force_core")
    )  # fmt: skip
    groups = int(P[plant_mod._P.groups])
    assert groups == (3 if vehicle == "odd" else 1)
    for _ in range(200):
        lam = rng.uniform(0.0, 1.0, n)
        P[plant_mod._P.lam : plant_mod._P.lam + n] = lam
        P[plant_mod._P.kl : plant_mod._P.kl + n] = lam * veh.rotor_drag_k_D_N_s_m
        W = rng.uniform(-1e4, 6e5, Wl.size)  # any numbers: squared speeds, lags, decays
        W[Wl.e : Wl.e + groups] = rng.uniform(0.0, 1.0, groups)
        Wj, Wp = W.copy(), W.tolist()
        Pp = P.tolist()
        for g in (-1, *range(groups)):
            assert _bits(sums_j(P, Wj, Wl.u, g)) == _bits(plant_mod._sums_core(Pp, Wp, Wl.u, g))
        args = (Wl.u_cmd, Wl.du, Wl.e)
        assert _bits(drag_j(P, Wj, *args)) == _bits(plant_mod._drag_core(Pp, Wp, *args))
        gdrag_j(P, Wj, *args, Wl.gd0)
        plant_mod._gdrag_core(Pp, Wp, *args, Wl.gd0)
        assert _bits(Wj) == _bits(Wp)
        s = rng.uniform(-5.0, 5.0, 13)
        s[6:10] /= np.linalg.norm(s[6:10])
        s = tuple(s.tolist())
        p = [tuple(rng.uniform(-20.0, 20.0, 6).tolist()) for _ in range(3)]
        d = [tuple(rng.uniform(0.0, 0.1, 4).tolist()) for _ in range(3)]
        Wj[Wl.gd_mid : Wl.gd_out] = rng.uniform(-0.1, 0.1, Wl.gd_out - Wl.gd_mid)
        Wp = Wj.tolist()
        og = (Wl.gd0, Wl.gd_mid, Wl.gd_end) if rng.random() < 0.5 else (-1, -1, -1)
        wind = tuple(rng.uniform(-3.0, 3.0, 3).tolist())
        contact = bool(rng.random() < 0.3)
        h = float(rng.uniform(1e-4, 1e-2))
        args = (s, h, *p, *d)
        rest = (*og, wind, contact)
        assert _bits(rk4_j(*args, Wj, *rest, K)) == _bits(
            plant_mod._rk4_core(*args, Wp, *rest, tuple(K))
        )
        dargs = (s[3:], p[0], d[0])
        assert _bits(deriv_j(*dargs, Wj, og[0], wind, contact, K)) == _bits(
            plant_mod._deriv_core(*dargs, Wp, og[0], wind, contact, tuple(K))
        )
        q = s[6:10]
        acc = tuple(rng.uniform(-30.0, 30.0, 3).tolist())
        assert _bits(sf_j(*q, *acc)) == _bits(plant_mod._specific_force_core(*q, *acc))


def test_the_compiled_kernels_run_the_same_code_objects_as_the_pure_path():
    """One source: every compiled function of the plant is a twin of a plain one (the same code
    object), and the compiled kernels call compiled twins, never the plain functions."""
    from numba.core.registry import CPUDispatcher

    ns = plant_mod._STEP_J.py_func.__globals__
    for name in (*plant_mod._TWINS, "_deriv_core", "_rk4_core", "rot_from_quat"):
        twin = ns[name]
        assert isinstance(twin, CPUDispatcher), name
        assert twin.py_func.__code__ is getattr(plant_mod, name).__code__, name
    assert plant_mod._deriv_core is not ns["_deriv_core"]  # the module's name stays plain


# -- trajectories --------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize(
    "vehicle", ["default", "full_inertia", "no_drag", "odd", "octo_x", "quad_x", "octo_coax_x8"]
)
def test_random_flight_with_rotor_faults_is_bit_identical(monkeypatch, vehicle):
    veh = {
        "default": Vehicle(),
        "full_inertia": Vehicle.from_overrides({"inertia_kg_m2": FULL_J}),
        "no_drag": Vehicle.from_overrides({"rotor_drag_k_D_N_s_m": 0.0}),
        "odd": odd_vehicle(),
    }.get(vehicle) or Vehicle(airframe=vehicle)
    nr = veh.n_rotors
    pure, fast = _pair(
        monkeypatch, vehicle=veh, initial_position_ned_m=(0.0, 0.0, -500.0),
        initial_omega_body_rad_s=(0.3, -0.2, 0.5),
    )  # fmt: skip
    counts = _count_kernel(fast)
    rng = np.random.default_rng(7)
    n = 3000
    cmds = _random_commands(rng, veh.u_bar_hover_rotors, n, 0.04)
    for k in range(0, n, 250):
        cmds[k] = veh.u_bar_hover_rotors.copy()  # the same command twice: motors settled
        cmds[k + 1] = veh.u_bar_hover_rotors.copy()
    faults = {1000: [(2, 0.6)], 1800: [(2, 1.0), (nr - 1, 0.7)], 2500: [(nr - 1, 0.5)]}
    if nr == 4:  # a quadrotor has no margin for such losses: milder ones
        faults = {1000: [(2, 0.9)], 1800: [(2, 1.0), (3, 0.9)], 2500: [(3, 0.85)]}
    _fly(pure, fast, cmds, _dts(n), faults, stabilise=True)
    assert not fast.on_ground and not fast.events
    z = fast.state_tuple()[2]
    L = fast.trace_layout
    speeds = fast.trace_tuple()[L.rotor : L.rotor + nr]
    assert -510.0 < z < -490.0 and len(set(speeds)) > 1 and L.nu - L.rotor == nr
    assert sum(counts.values()) == n  # every step in one kernel call, all its substeps done
    assert set(counts) == {("step", m, m) for m in (1, 3, 5)}  # (dt of 1, 2.5, 3, 4.7 ms)


@pytest.mark.parametrize(
    "wind",
    [
        {"mean_ned_m_s": (3.0, -1.0, 0.2), "turbulence_sigma_m_s": 1.0},  # 8785C low altitude
        {"mean_ned_m_s": (0.0, 0.0, 0.0), "turbulence_sigma_m_s": 2.0, "length_scale_m": 7.0},
        {"mean_ned_m_s": (-4.0, 2.0, 0.0)},  # mean wind only: no noise drawn
    ],
    ids=["low_altitude", "isotropic", "mean_only"],
)
def test_wind_and_turbulence_in_the_kernel_stay_identical(monkeypatch, wind):
    pure, fast = _pair(monkeypatch, seed=3, wind=wind, initial_position_ned_m=(0.0, 0.0, -20.0))
    counts = _count_kernel(fast)
    rng = np.random.default_rng(8)
    n = 1500
    # 4500 substeps: the noise crosses a block (4096 steps of 5 normals) inside a step
    _fly(pure, fast, _random_commands(rng, fast.vehicle.u_bar_hover, n), _dts(n), {700: [(4, 0.5)]})
    # a step is one kernel call that does all its substeps, the wind drawn inside; it resumes
    # only after an event (the random commands tumble the vehicle a few times)
    stops = _calls(counts, stopped=True)
    assert _calls(counts, "step") == n and _calls(counts, "run") == stops < 20
    assert fast.wind_ned_m_s.tolist() == list(fast._wind.wind_ned_m_s)
    if "turbulence_sigma_m_s" in wind:
        assert len({tuple(fast.wind_ned_m_s)}) == 1 and any(x != 0.0 for x in fast.wind_ned_m_s)
        assert tuple(fast.wind_ned_m_s) != wind["mean_ned_m_s"]
    else:
        assert tuple(fast.wind_ned_m_s) == wind["mean_ned_m_s"]


@pytest.mark.parametrize("vehicle", [None, "octo_coax_x8"])  # upright path, general path
@pytest.mark.slow
def test_landing_touchdown_rest_take_off_and_impact_crash(monkeypatch, vehicle):
    veh = Vehicle(airframe=vehicle) if vehicle else Vehicle()
    pure, fast = _pair(monkeypatch, vehicle=veh, initial_position_ned_m=(0.0, 0.0, -1.0),
                       initial_velocity_ned_m_s=(1.5, -0.5, 0.0))  # fmt: skip
    counts = _count_kernel(fast)
    rng = np.random.default_rng(9)
    u0 = fast.vehicle.u_bar_hover_rotors
    phases = [(800, 0.5), (400, -1.5), (1500, 0.5), (500, -2.5), (600, None)]  # (steps, vz_ref)
    cmds, vz_ref = [], []
    for steps, vz in phases:  # land, take off, land, climb, rotors idle: fall and crash
        cmds += _random_commands(rng, u0 if vz is not None else 0.0 * u0, steps, 0.02)
        vz_ref += [vz] * steps
    cmds[-600:] = [np.zeros(veh.n_rotors)] * 600
    _fly(pure, fast, cmds, _dts(len(cmds)), vz_ref=vz_ref)
    kinds = [e["kind"] for e in fast.events]
    if vehicle is None:
        assert kinds == ["touchdown", "touchdown", "touchdown", "crash"], fast.events
    else:  # the same phases, another vehicle: a bounce may add a touchdown
        assert kinds[-1] == "crash" and set(kinds[:-1]) == {"touchdown"} and len(kinds) >= 4
    assert fast.events[0]["impact_speed_m_s"] < 1.0  # soft landings
    assert fast.events[-1]["impact_speed_m_s"] > fast.crash_impact_speed_m_s
    assert fast.on_ground and fast.crashed
    assert counts.get(("step", 3, 3), 0) > 500  # airborne steps in one kernel call
    assert _calls(counts, stopped=True) >= 3  # stopped at each first contact (and on the ground)


def test_rotor_killed_in_hover_tilts_past_90_deg_the_same_crash(monkeypatch):
    pure, fast = _pair(monkeypatch, initial_position_ned_m=(0.0, 0.0, -200.0))
    counts = _count_kernel(fast)
    rng = np.random.default_rng(12)
    n = 800
    cmds = _random_commands(rng, fast.vehicle.u_bar_hover, n, 0.01)
    _fly(pure, fast, cmds, [0.003] * n, {50: [(3, 0.0)]})  # open loop: rolls over
    crash = [e for e in fast.events if e["kind"] == "crash"]
    assert crash and crash[0]["impact_speed_m_s"] is None and crash[0]["tilt_deg"] > 90.0
    assert _calls(counts, stopped=True) >= 1  # the kernel stopped at the tilt
    assert not fast.on_ground


def test_start_on_the_ground_and_take_off(monkeypatch):
    pure, fast = _pair(monkeypatch, initial_position_ned_m=(0.0, 0.0, 0.0))
    counts = _count_kernel(fast)
    u0 = fast.vehicle.u_bar_hover
    rng = np.random.default_rng(10)
    cmds = [np.full(6, 0.3 * u0)] * 100 + _random_commands(rng, 1.2 * u0, 900, 0.03)
    _fly(pure, fast, cmds, _dts(len(cmds)))
    assert not fast.on_ground and fast.state_tuple()[2] < -1.0
    assert counts.get(("step", 3, 3), 0) > 500


def test_validation_unchanged_and_no_nan_reaches_the_state(monkeypatch):
    pure, fast = _pair(monkeypatch, initial_position_ned_m=(0.0, 0.0, -10.0))
    before = fast.state_tuple()
    for bad in ([0.5] * 5 + [math.nan], np.array([0.5] * 5 + [math.inf]), [0.5] * 5):
        for p in (pure, fast):
            with pytest.raises(ValueError):
                p.step(bad, 0.003)
    with pytest.raises(ValueError):
        fast.step(np.full(6, 0.5), math.nan)
    assert fast.state_tuple() == before
    pure.step(np.full(6, 0.5), 0.003)
    fast.step(np.full(6, 0.5), 0.003)
    _assert_same(pure, fast, "after refused input")
