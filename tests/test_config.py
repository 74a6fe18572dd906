"""The shared configuration base (hexftc/model/config.py) and the schemas built on it: one-line
messages naming the path and the value, construction validating like loading, the allocator
options matching the allocators, the limits shared with the wire, and the entry points
refusing a bad scenario or [controller] table with one line and exit code 2."""

from __future__ import annotations

import copy
import dataclasses
import math
import typing

import pytest

import hexftc.control.allocation as alloc_pkg
from hexftc.control import config as cc
from hexftc.control.allocation import ALLOCATORS, make_allocator
from hexftc.control.allocation import common as alloc_common
from hexftc.model.config import (
    MAX_DURATION_S,
    MAX_TARGET_DISTANCE_M,
    MAX_YAW_RATE_RAD_S,
    ConfigError,
    path_text,
    schema,
)
from hexftc.model.vehicle import Vehicle, VehicleError
from hexftc.scenario import ScenarioError, parse_scenario
from hexftc.scenario.config import FaultEvent, PositionCommand, SensorConfig, SensorConfigError


def test_path_text():
    assert path_text(("faults", 2, "rotor")) == "faults[2].rotor"
    assert path_text(("inertia_kg_m2", 1, 2), "vehicle") == "vehicle.inertia_kg_m2[1][2]"
    assert path_text((), "controller") == "controller"


@pytest.mark.parametrize(
    "make, error, message",
    [
        (lambda: Vehicle(mass_kg=0.0), VehicleError, "vehicle.mass_kg = 0.0: must be > 0 kg"),
        (lambda: Vehicle(omega_max_rad_s=100.0), VehicleError,
         "vehicle.omega_min_rad_s = 120.0: must be < omega_max_rad_s = 100.0"),
        (lambda: SensorConfig(gps_rate_hz=-1), SensorConfigError,
         "sensors.gps_rate_hz = -1: must be > 0 Hz"),
        (lambda: FaultEvent(1.0, 0, 0.0), ScenarioError, "rotor = 0: must be >= 1"),
        (lambda: PositionCommand(0.0, (0.0, 0.0)), ScenarioError,
         "position_ned_m = (0.0, 0.0): must be a list of 3 numbers"),
        (lambda: cc.NavConfig(gate_sigma=True), cc.NavConfigError,
         "nav.gate_sigma = True: must be a number"),
        (lambda: cc.EstimatorConfig(p=2.5), cc.EstimatorError,
         "estimator.p = 2.5: must be an integer >= 1"),
        (lambda: cc.PositionConfig(K_i=(0.1, 0.1, -0.1)), cc.ControllerConfigError,
         "controller.position.K_i[2] = -0.1: must be >= 0"),
        (lambda: dataclasses.replace(cc.AttitudeConfig(), ref_zeta=math.inf),
         cc.ControllerConfigError, "controller.attitude.ref_zeta = inf: must be finite"),
        (lambda: cc.ControllerConfig(allocator="newton", allocator_options={"tau": 1.0}),
         cc.ControllerConfigError,
         "controller.allocator_options.tau = 1.0: must be < 1"),
        (lambda: cc.ControllerConfig.from_overrides({"estimator": {"T_f_s": 0, "p": 0}}),
         cc.EstimatorError.__base__, "controller.estimator.T_f_s = 0: must be > 0 s (and 1 more)"),
    ],
)  # fmt: skip
def test_construction_raises_the_schema_error_in_one_line(make, error, message):
    with pytest.raises(error) as e:
        make()
    assert str(e.value) == message or (message in str(e.value) and "known" in str(e.value))
    assert isinstance(e.value, ConfigError) and isinstance(e.value, ValueError)


def test_missing_and_unknown_keys():
    with pytest.raises(ScenarioError) as e:
        parse_scenario({"duration_s": 1.0, "faults": [{"t_s": 0.5, "rotor": 2}]}, name="x")
    assert str(e.value) == "faults[0].effectiveness: missing"
    with pytest.raises(ScenarioError) as e:
        parse_scenario({"duration_s": 1.0, "wind": {"gusts": 1}}, name="x")
    assert str(e.value) == (
        "wind.gusts = 1: unknown key (known: mean_ned_m_s, turbulence_sigma_m_s, "
        "length_scale_m, min_airspeed_m_s)"
    )
    with pytest.raises(ScenarioError) as e:  # `source` is set by the loader, not a key
        parse_scenario({"duration_s": 1.0, "colour": 1}, name="x")
    assert "source" not in str(e.value) and "controller)" in str(e.value)


def test_schemas_are_frozen_dataclasses_comparing_by_fields():
    v = Vehicle()
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.mass_kg = 2.0
    assert v == Vehicle() and v != Vehicle(mass_kg=1.6) and hash(v) == hash(Vehicle())
    assert dataclasses.replace(v, mass_kg=3.0).hover_thrust_N == pytest.approx(3.0 * 9.80665)
    assert (
        Vehicle.from_overrides({"mass_kg": 2}, base=Vehicle(arm_length_m=0.3)).arm_length_m == 0.3
    )
    c = cc.ControllerConfig.from_overrides({"position": {"K_x": [1, 1, 1]}})
    merged = cc.ControllerConfig.from_overrides({"position": {"K_v": [2, 2, 2]}}, base=c)
    assert merged.position.K_x == (1.0, 1.0, 1.0) and merged.position.K_v == (2.0, 2.0, 2.0)
    assert dataclasses.asdict(c)["position"]["K_x"] == (1.0, 1.0, 1.0)


def test_computed_limits_are_refused_in_a_table():
    for section, key in cc.COMPUTED:
        with pytest.raises(cc.ControllerConfigError, match=f"controller.{section}.{key} = 3.0: "
                           "is set from the vehicle"):  # fmt: skip
            cc.ControllerConfig.from_overrides({section: {key: 3.0}})


def schema_copy(cls, **defaults):
    """A copy of the schema class `cls` whose defaults are `defaults` (types, ranges and
    messages kept): what the allocator would see if the schema's default changed."""
    ns = {"__annotations__": {}}
    for key, value in defaults.items():
        info = copy.copy(cls.__pydantic_fields__[key])
        info.default = value
        ns["__annotations__"][key] = info.annotation
        ns[key] = info
    return schema(cls.config_error, cls.config_prefix)(type(cls.__name__, (cls,), ns))


# A valid value other than the default for every allocator option (every field of every options
# schema must be here: a new option gets its single-source check too).
CHANGED_DEFAULTS = {
    "max_iter": 3, "tol": 1e-10, "mu": 2e-4, "W": (50.0, 40.0, 10.0, 2.0), "row_scaling": False,
    "margin": 2e-3, "tau": 0.8, "k_max": 2, "i_max": 7, "eps": 5.0, "alpha": 0.4, "c": 0.2,
    "g_tol": 1e-6, "gamma": 1e4, "u_pref": (0.4, 0.4, 0.4, 0.4, 0.4, 0.4), "rcond": 1e-8,
}  # fmt: skip


def _in_force(alloc, key):
    """The value of option `key` the allocator computes with."""
    if key in ("W", "row_scaling"):  # the allocation problem's
        return tuple(alloc.problem.W) if key == "W" else alloc.problem.row_scaling
    value = getattr(alloc, key)
    return tuple(value) if key == "u_pref" else value


def test_allocator_names_are_one_literal():
    assert (
        cc.ALLOCATOR_NAMES
        == typing.get_args(cc.AllocatorName)
        == ("paper", "newton", "wls", "pinv")
    )
    assert tuple(ALLOCATORS) == tuple(cc.ALLOCATOR_OPTIONS) == cc.ALLOCATOR_NAMES
    assert cc.DEFAULT_ALLOCATOR in cc.ALLOCATOR_NAMES
    assert cc.ControllerConfig().allocator == cc.DEFAULT_ALLOCATOR
    assert (
        cc.ESTIMATOR_MODES == typing.get_args(cc.EstimatorMode) == ("adaptive", "oracle", "nominal")
    )
    assert not hasattr(alloc_pkg, "DEFAULT_ALLOCATOR")  # one definition: hexftc.control.config
    assert alloc_common.DEFAULT_W is cc.DEFAULT_W and alloc_common.DEFAULT_MU is cc.DEFAULT_MU
    with pytest.raises(cc.ControllerConfigError, match="must be one of 'paper', 'newton'"):
        cc.ControllerConfig(allocator="lsq")


@pytest.mark.parametrize("name", cc.ALLOCATOR_NAMES)
def test_allocators_are_built_from_their_options_schema(name):
    cls, schema_cls = ALLOCATORS[name], cc.ALLOCATOR_OPTIONS[name]
    assert cls.Options is schema_cls
    alloc = make_allocator(name)
    assert alloc.options == schema_cls()
    fields = [f.name for f in dataclasses.fields(schema_cls)]
    assert set(fields) <= set(CHANGED_DEFAULTS), set(fields) - set(CHANGED_DEFAULTS)
    for key in fields:  # the schema's defaults are the values in force
        default = getattr(schema_cls(), key)
        if default is not None:
            assert _in_force(alloc, key) == default, key
    given = schema_cls(**{fields[0]: CHANGED_DEFAULTS[fields[0]]})  # an options object ...
    assert make_allocator(name, options=given).options == given  # ... is taken as it is
    with pytest.raises(cc.ControllerConfigError) as e:  # the schema's one-line message
        make_allocator(name, bogus=1)
    assert str(e.value).startswith("controller.allocator_options.bogus = 1: unknown key (known: ")


@pytest.mark.parametrize("name", cc.ALLOCATOR_NAMES)
def test_allocator_defaults_follow_the_schema(name, monkeypatch):
    """Change every default in a copy of the schema: the allocator computes with the copy's
    values (no default written again in the allocator)."""
    cls, schema_cls = ALLOCATORS[name], cc.ALLOCATOR_OPTIONS[name]
    keys = [f.name for f in dataclasses.fields(schema_cls)]
    changed = schema_copy(schema_cls, **{k: CHANGED_DEFAULTS[k] for k in keys})
    monkeypatch.setattr(cls, "Options", changed)
    alloc = make_allocator(name)
    for key in keys:
        assert _in_force(alloc, key) == CHANGED_DEFAULTS[key], key
    with pytest.raises(cc.ControllerConfigError):  # and its ranges
        make_allocator(name, W=(1.0, 1.0, 0.0, 1.0))


def test_a_changed_default_changes_the_flight_of_the_allocator(monkeypatch):
    """Behaviour, not only attributes: newton with a schema default of one iteration per call
    stops after one (the default, 10, needs more from a cold start on this demand)."""
    nu, lam = (40.0, 0.3, -0.2, 0.05), [1.0, 1.0, 0.0, 1.0, 1.0, 1.0]
    make_allocator("newton").allocate(nu, lam)
    default = make_allocator("newton")
    default.allocate(nu, lam)
    assert default.stats["iterations"] > 1
    monkeypatch.setattr(ALLOCATORS["newton"], "Options", schema_copy(cc.NewtonOptions, max_iter=1))
    one = make_allocator("newton")
    one.allocate(nu, lam)
    assert one.stats["iterations"] == 1


def test_allocator_options_reach_the_allocator_converted():
    from hexftc.control.controller import Controller

    ctrl = Controller(config={"allocator_options": {"gamma": 1000, "max_iter": 5}})
    assert ctrl.allocator.gamma == 1000.0 and ctrl.allocator.max_iter == 5
    assert ctrl.cfg.allocator_options == {"gamma": 1000.0, "max_iter": 5}


# -- limits shared with the wire ----------------------------------------------------------------
def _wire_accepts(position_ned_m, yaw_rate_rad_s) -> bool:
    mio = pytest.importorskip("hexftc.link.wire")
    mav = mio.make_mav(1, 1)
    msg = mio.position_target_to_msg(mav, 0, position_ned_m, yaw_rate_rad_s, 191)
    (decoded,) = mio.DatagramParser().parse(mio.pack(mav, msg))
    try:
        mio.msg_to_position_target(decoded)
    except mio.MavlinkInputError:
        return False
    return True


def _scenario_accepts(position_ned_m, yaw_rate_deg_s) -> bool:
    cmd = {"t_s": 1.0, "position_ned_m": list(position_ned_m), "yaw_rate_deg_s": yaw_rate_deg_s}
    try:
        parse_scenario({"duration_s": 2.0, "commands": [cmd]}, name="x")
    except ScenarioError:
        return False
    return True


@pytest.mark.parametrize(
    "position, yaw_rate_deg_s",
    [
        ((MAX_TARGET_DISTANCE_M, -MAX_TARGET_DISTANCE_M, 0.0), 0.0),
        ((MAX_TARGET_DISTANCE_M + 1.0, 0.0, 0.0), 0.0),
        ((0.0, 0.0, -MAX_TARGET_DISTANCE_M - 1.0), 0.0),
        ((0.0, 5e4, 0.0), 0.0),
        ((0.0, 0.0, -10.0), math.degrees(MAX_YAW_RATE_RAD_S)),
        ((0.0, 0.0, -10.0), -573.0),
        ((0.0, 0.0, -10.0), 10.0),
    ],
)
def test_scenario_and_wire_accept_the_same_targets(position, yaw_rate_deg_s):
    """What the plant sends (the scenario's command, yaw rate in rad/s) is accepted by the
    companion's decoder exactly when the scenario loader accepted it."""
    wire = _wire_accepts(position, math.radians(yaw_rate_deg_s))
    assert _scenario_accepts(position, yaw_rate_deg_s) == wire


def test_duration_bound():
    assert parse_scenario({"duration_s": MAX_DURATION_S}, name="x").duration_s == MAX_DURATION_S
    for bad in (MAX_DURATION_S * 1.000001, 1e300):
        with pytest.raises(ScenarioError, match="duration_s = .*: must be <= 1000000 s"):
            parse_scenario({"duration_s": bad}, name="x")


# -- entry points -------------------------------------------------------------------------------
@pytest.mark.parametrize("sub", ["sim", "launch"])
@pytest.mark.parametrize(
    "content, needle",
    [
        (b"duration_s = 5.0\n[controller]\nallocator = 'magic'\n",
         "controller.allocator = 'magic': must be one of 'paper', 'newton', 'wls' or 'pinv'"),
        (b"duration_s = 5.0\n[controller.estimator]\ngamma_0 = 3.0\n",
         "controller.estimator.gamma_0 = 3.0: must be < 2"),
        (b"duration_s = 5.0\n[controller]\nallocator_options = { k_max = 3 }\n",
         "controller.allocator_options.k_max = 3: unknown key"),
        (b"duration_s = 1e300\n", "duration_s = 1e+300: must be <= 1000000 s"),
        (b"duration_s = 5.0\nname = '\xff'\n", "not UTF-8 text"),
        (b"duration_s = [\n", "not valid TOML"),
    ],
)  # fmt: skip
def test_entry_points_refuse_bad_input_with_one_line_before_starting(
    sub, content, needle, tmp_path, capsys
):
    pytest.importorskip("pymavlink")
    from hexftc.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_bytes(content)
    out = tmp_path / "out"
    assert main([sub, str(bad), "--out", str(out), "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and str(bad) in err and len(err.splitlines()) == 1, err
    assert err.startswith(f"hexftc {sub}: ")
    assert not out.exists()  # nothing started, nothing written


def test_validated_objects_pickle_and_copy():
    """Campaign workers (dask) and subprocesses get scenarios and configs by pickle: the round
    trip keeps the fields, the derived vehicle matrices and the timeline helpers."""
    import copy
    import pickle

    from hexftc.control.config import controller_config
    from hexftc.scenario import load_scenario

    s = load_scenario()
    s2 = pickle.loads(pickle.dumps(s))
    assert s2 == s and s2.effectiveness_at(80.0) == s.effectiveness_at(80.0)
    assert (s2.vehicle.B_nu_omega == s.vehicle.B_nu_omega).all()
    c = controller_config(s)
    assert pickle.loads(pickle.dumps(c)) == c and copy.deepcopy(s) == s
