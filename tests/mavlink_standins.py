"""Tiny stand-ins for the core objects, to test the MAVLink transport alone (a factory module).

A point-mass "plant" whose acceleration is a fixed linear map of u_bar and a PD "controller"
that inverts it. No attitude dynamics: these exercise sockets, timing and routing, not physics.
Used by tests/test_mavlink_*.py via `--factory mavlink_standins` (tests/ on PYTHONPATH).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hexftc.model.geodesy import lla_to_ned, ned_to_lla
from hexftc.model.sensing import (
    AttitudeSample,
    GpsSample,
    ImuSample,
    quantize_attitude,
    quantize_gps,
    quantize_imu,
)
from hexftc.model.vehicle import G_M_S2

G = G_M_S2
HOVER = 0.5  # u_bar of all six rotors that balances gravity
A_MAX = 2.0 * G  # vertical specific force at u_bar = 1 (all rotors)
K_XY = 4.0  # m/s^2 per unit of differential command
LAMBDA_TH = 0.5


@dataclass
class Command:
    t_s: float
    position_ned_m: tuple
    yaw_rate_deg_s: float = 0.0


@dataclass
class Fault:
    t_s: float
    rotor: int
    effectiveness: float


@dataclass
class Scenario:
    name: str = "standin"
    duration_s: float = 3.0
    seed: int = 1
    home_lla: tuple = (47.0, 8.0, 500.0)
    initial_position_ned_m: tuple = (0.0, 0.0, -2.0)
    initial_yaw_deg: float = 0.0
    vehicle: object = None
    sensors: dict = field(default_factory=dict)
    wind: object = None
    commands: list = field(default_factory=lambda: [Command(0.0, (0.0, 0.0, -2.0))])
    faults: list = field(default_factory=list)
    controller: dict = field(default_factory=dict)

    def command_at(self, t_s: float):
        c = None
        for x in self.commands:
            if x.t_s <= t_s:
                c = x
        return c


def load_scenario(path):
    """None -> default; else a TOML with the Scenario fields (commands/faults as tables)."""
    if path is None:
        return Scenario()
    import tomllib

    with open(path, "rb") as fh:
        d = tomllib.load(fh)
    d["commands"] = [Command(**c) for c in d.get("commands", [])] or Scenario().commands
    d["faults"] = [Fault(**f) for f in d.get("faults", [])]
    for k in ("home_lla", "initial_position_ned_m"):
        if k in d:
            d[k] = tuple(d[k])
    return Scenario(**d)


@dataclass
class _State:
    position_ned_m: list
    velocity_ned_m_s: list
    quaternion_wxyz: tuple = (1.0, 0.0, 0.0, 0.0)
    omega_body_rad_s: tuple = (0.0, 0.0, 0.0)
    rotor_speed_rad_s: tuple = (500.0,) * 6


class StandinPlant:
    """Point mass: a = (K_XY (u1+u6-u3-u4)/2, K_XY (u2-u5), G - A_MAX mean(lam u))."""

    def __init__(self, initial_position_ned_m=(0.0, 0.0, 0.0), seed=0):
        self.state = _State(list(initial_position_ned_m), [0.0, 0.0, 0.0])
        self.effectiveness = [1.0] * 6
        self.t_s = 0.0
        self.crashed = False
        self.events: list = []
        self.nu_true = (0.0, 0.0, 0.0, 0.0)
        self.wind_ned_m_s = (0.0, 0.0, 0.0)
        self._rng = np.random.default_rng(seed)
        self.last_accel = (0.0, 0.0, -G)

    def set_effectiveness(self, rotor: int, value: float) -> None:
        if not (1 <= rotor <= 6 and 0.0 <= value <= 1.0):
            raise ValueError(f"rotor={rotor}, value={value}")
        self.effectiveness[rotor - 1] = float(value)
        self.events.append({"kind": "fault", "t_s": self.t_s, "rotor": rotor, "value": value})

    def step(self, u_bar, dt_s: float) -> None:
        u = [float(u_bar[i]) * self.effectiveness[i] for i in range(6)]
        ax = K_XY * (u[0] + u[5] - u[2] - u[3]) / 2.0
        ay = K_XY * (u[1] - u[4])
        f = A_MAX * sum(u) / 6.0
        az = G - f
        self.last_accel = (ax, ay, -f)
        s = self.state
        for i, a in enumerate((ax, ay, az)):
            s.velocity_ned_m_s[i] += a * dt_s
            s.position_ned_m[i] += s.velocity_ned_m_s[i] * dt_s
        self.t_s += dt_s
        if s.position_ned_m[2] > 0.0:
            self.crashed = True


class StandinSensors:
    """IMU/attitude every call, GPS every 100 ms (time of validity = sample time), seeded noise."""

    def __init__(self, home_lla, seed=0):
        self.home = tuple(home_lla)
        self.rng = np.random.default_rng(seed)

    def sample(self, plant, t_us):
        n = self.rng.normal(0.0, 0.01, 3)
        a = plant.last_accel
        imu = quantize_imu(ImuSample(t_us, (a[0] + n[0], a[1] + n[1], a[2] + n[2]), (0.0,) * 3))
        att = quantize_attitude(AttitudeSample(t_us, 0.0, 0.0, 0.0))
        gps = None
        if t_us % 100_000 == 0:
            lat, lon, alt = ned_to_lla(*plant.state.position_ned_m, *self.home)
            v = plant.state.velocity_ned_m_s
            gps = quantize_gps(GpsSample(t_us, lat, lon, alt, (v[0], v[1], v[2])))
        return imu, att, gps


class StandinController:
    """PD on the last GPS fix, inverted through the stand-in plant's linear map."""

    def __init__(self, home_lla):
        self.home = tuple(home_lla)
        self.x_c = None
        self.x_d = (0.0, 0.0, 0.0)
        self.v_d = (0.0, 0.0, 0.0)
        self.yaw_rate = 0.0
        self.pos = None
        self.vel = (0.0, 0.0, 0.0)
        self.lam_hat = np.ones(6)
        self.detected = np.zeros(6, dtype=bool)
        self.u_bar = np.full(6, HOVER)
        self.steps = 0

    def set_position_command(self, position_ned_m, yaw_rate_rad_s):
        p = tuple(float(x) for x in position_ned_m)
        if not all(math.isfinite(x) for x in p) or not math.isfinite(yaw_rate_rad_s):
            raise ValueError(f"position_ned_m={position_ned_m}, yaw_rate={yaw_rate_rad_s}")
        self.x_c = p
        self.x_d = p
        self.yaw_rate = float(yaw_rate_rad_s)

    def step(self, imu, att, gps):
        u = self.command(imu, att, gps)
        self.learn()
        return np.array(u)

    def learn(self):
        pass  # nothing to learn

    def command(self, imu, att, gps):
        self.steps += 1
        if gps is not None:
            self.pos = lla_to_ned(gps.lat_deg, gps.lon_deg, gps.alt_m, *self.home)
            self.vel = gps.vel_ned_m_s
        if self.pos is None or self.x_c is None:
            return self.u_bar.tolist()
        a = [2.0 * (self.x_c[i] - self.pos[i]) - 2.5 * self.vel[i] for i in range(3)]
        mean = min(1.0, max(0.0, (G - a[2]) / A_MAX))
        dx = max(-0.2, min(0.2, a[0] / K_XY / 2.0))
        dy = max(-0.2, min(0.2, a[1] / K_XY / 2.0))
        u = [mean + dx, mean + dy, mean - dx, mean - dx, mean - dy, mean + dx]
        self.u_bar = np.clip(np.array(u), 0.0, 1.0)
        return self.u_bar.tolist()


def build_plant(scenario, seed):
    p = StandinPlant(scenario.initial_position_ned_m, seed)
    return p, StandinSensors(scenario.home_lla, seed + 1)


def build_controller(scenario, overrides):
    return StandinController(scenario.home_lla)


def plant_row(plant, t_s, u_bar_applied, sensors=None):
    return {
        "t_s": t_s,
        "pos_true_ned_m": tuple(plant.state.position_ned_m),
        "vel_true_ned_m_s": tuple(plant.state.velocity_ned_m_s),
        "lambda_true": tuple(plant.effectiveness),
        "u_bar_applied": tuple(u_bar_applied),
    }


def controller_row(ctrl, t_s):
    x_c = ctrl.x_c if ctrl.x_c is not None else (math.nan,) * 3
    return {"t_s": t_s, "pos_cmd_ned_m": tuple(x_c), "u_bar_cmd": tuple(ctrl.u_bar)}


from hexftc.outputs.trace import (  # noqa: E402, F401 - the real join and recorder, not copies
    TraceRecorder,
    merge_by_time,
)


def summarize(tr, scenario, meta):
    err = np.linalg.norm(tr["pos_true_ned_m"] - tr["pos_cmd_ned_m"], axis=1)
    return {
        "final_position_ned_m": tr["pos_true_ned_m"][-1].tolist(),
        "max_position_error_m": float(np.nanmax(err)),
        "n_rows": int(len(tr["t_s"])),
        "meta": meta,
    }
