"""`hexftc ardupilot-physics`: the plant as ArduPilot SITL's physics (its JSON backend).

`JsonPhysics` is a thin shell around the existing `sitl.plant.Plant`: a UDP socket on
127.0.0.1 (port 9002 + 10 * instance, where ArduPilot's `-I N` sends), and per servo
datagram one lockstep exchange: pwm -> u_bar of our rotors (`motors.MotorOutput`, the motor
map of `frames`), `plant.step(u_bar, 1 / frame_rate)`, then the state line back
(`json_link`). A datagram resent with the same frame count (ArduPilot resends after ~1 s
without an answer) gets the same answer again, the plant not stepped. Only the first sender is
answered (ArduPilot's socket; anything else on the port is dropped and counted). Rotor faults
(`schedule_faults`) and the scenario's wind are the plant's: ArduPilot is not told.

Alone (this module's command) it serves an ArduCopter started by someone else
(`arducopter --model JSON:127.0.0.1 ...`, or ArduPilot's sim_vehicle.py `-f JSON`), with the
scenario's faults at their times from the first datagram; `hexftc ardupilot` runs the whole
flight (docs/ardupilot.md).
"""

from __future__ import annotations

import argparse
import math
import sys
from types import SimpleNamespace

from hexftc import args as cli_args
from hexftc.link import transport
from hexftc.scenario.timeline import Timeline
from sitl.ardupilot import json_link
from sitl.ardupilot.frames import FrameError, MotorMap, frame_for
from sitl.ardupilot.motors import MotorOutput
from sitl.build import build_wind
from sitl.plant import Plant

INSTANCE_PORT_STEP = 10  # ArduPilot's -I N adds 10 N to its ports


def physics_port(instance: int) -> int:
    return json_link.DEFAULT_PORT + INSTANCE_PORT_STEP * int(instance)


def ground_plant(scenario, seed: int | None = None) -> Plant:
    """The scenario's plant (vehicle, wind) standing on the ground below its initial position,
    rotors at idle: ArduCopter takes off itself."""
    seed = scenario.seed if seed is None else int(seed)
    n, e, _ = scenario.initial_position_ned_m
    return Plant(
        vehicle=scenario.vehicle,
        seed=seed,
        wind=build_wind(scenario, seed),
        initial_position_ned_m=(float(n), float(e), 0.0),
        initial_yaw_rad=math.radians(scenario.initial_yaw_deg),
    )


class JsonPhysics:
    """The lockstep server (module docstring). `exchange(timeout_s)` serves one datagram:
    returns 1 (the plant stepped), 0 (nothing arrived in time), -1 (a resend, a foreign or bad
    datagram: answered or dropped, the plant not stepped)."""

    def __init__(
        self, plant: Plant, motor_map: MotorMap, output: MotorOutput, port: int, host="127.0.0.1"
    ):
        self.plant = plant
        self.motor_map = motor_map
        self.output = output
        self.turn = json_link.BodyTurn(motor_map.yaw_offset_deg)
        # (our rotor index 0-based, ArduPilot's servo index 0-based) per motor
        self._pairs = tuple((r - 1, k) for k, r in enumerate(motor_map.rotor_of_motor))
        self.u_bar = [0.0] * len(motor_map.rotor_of_motor)  # the plant's command, our order
        self.pwm: tuple[int, ...] = ()
        self.sock = transport.udp_socket(port, host)
        self.sock.setblocking(True)
        self.port = port
        self.peer = None
        self._last_count = None
        self._reply = b""
        self._faults: Timeline | None = None  # the scenario's rotor faults
        self._t0_s = 0.0  # plant time of the scenario's t = 0
        self.frame_rate_hz = 0
        self.stats = {"frames": 0, "resent": 0, "foreign": 0, "bad": 0}

    def schedule_faults(self, faults, t0_s: float = 0.0) -> None:
        """Rotor faults (objects with t_s, rotor, effectiveness; scenario times) at plant time
        t0_s + t_s, applied before the first step that starts then or later (the scenario's
        `Timeline`, as `hexftc sim` and the plant process step it)."""
        self._faults = Timeline(SimpleNamespace(faults=tuple(faults), commands=()))
        self._t0_s = float(t0_s)

    def _apply_faults(self) -> None:
        if self._faults is not None:
            for f in self._faults.due(self.plant.t_s - self._t0_s).faults:
                self.plant.set_effectiveness(f.rotor, f.effectiveness)

    def exchange(self, timeout_s: float | None) -> int:
        self.sock.settimeout(timeout_s)
        try:
            data, addr = self.sock.recvfrom(512)
        except TimeoutError:
            return 0
        except ConnectionRefusedError:  # ICMP of an earlier answer to a closed port
            return -1
        if self.peer is None:
            self.peer = addr
        elif addr != self.peer:
            self.stats["foreign"] += 1
            return -1
        try:
            pkt = json_link.parse_servo(data)
        except ValueError:
            self.stats["bad"] += 1
            return -1
        if pkt.frame_count == self._last_count and self._reply:
            self.stats["resent"] += 1
            self.sock.sendto(self._reply, addr)
            return -1
        self._last_count = pkt.frame_count
        self.frame_rate_hz = pkt.frame_rate_hz
        self.pwm = pkt.pwm
        out, ub = self.output, self.u_bar
        for i, k in self._pairs:
            ub[i] = out.u_bar(pkt.pwm[k], i)
        self._apply_faults()
        p = self.plant
        p.step(ub, 1.0 / pkt.frame_rate_hz)
        self._reply = json_link.plant_state_line(
            p.state_tuple(), p.specific_force_frd_m_s2, p.t_s, self.turn
        )
        self.sock.sendto(self._reply, addr)
        self.stats["frames"] += 1
        return 1

    def close(self) -> None:
        self.sock.close()


def build_physics(scenario, seed=None, instance: int = 0, frame: str | None = None, port=None):
    """The plant on the ground, the frame's motor map, the ESC model, the socket
    (ValueError / PortError, one line, on a bad airframe or a busy port)."""
    plant = ground_plant(scenario, seed)
    try:
        mmap = frame_for(plant.vehicle, frame)
    except FrameError as exc:
        raise ValueError(str(exc)) from None
    output = MotorOutput.for_vehicle(plant.vehicle)
    return JsonPhysics(plant, mmap, output, physics_port(instance) if port is None else port)


def add_arguments(p: argparse.ArgumentParser) -> None:
    cli_args.add_scenario(p, optional=False)
    p.add_argument("--instance", type=int, default=0, help="ArduPilot's -I N: port 9002 + 10 N")
    p.add_argument("--seed", type=cli_args.seed, default=None, help="override the scenario's")


class _Serve:
    def __init__(self, args) -> None:
        from hexftc.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        if not 0 <= args.instance <= 100:
            raise ValueError(f"--instance {args.instance}: must be 0..100")
        self.phys = build_physics(scenario, args.seed, args.instance)
        self.phys.schedule_faults(scenario.faults)
        self.stop = False
        m = self.phys.motor_map
        print(
            f"hexftc ardupilot-physics: 127.0.0.1:{self.phys.port}, frame {m.frame.name} "
            f"(FRAME_CLASS {m.frame.frame_class}, FRAME_TYPE {m.frame.frame_type}), "
            f"ArduPilot motor k -> rotor {list(m.rotor_of_motor)}, nose at "
            f"{m.yaw_offset_deg:g} deg; MOT_* {self.phys.output.parameters()}",
            file=sys.stderr,
        )

    def run(self) -> int:
        while not self.stop:
            self.phys.exchange(0.2)
        return 0

    def close(self) -> None:
        s = self.phys.stats
        print(f"hexftc ardupilot-physics: {s}, t = {self.phys.plant.t_s:.2f} s", file=sys.stderr)
        self.phys.close()


def run_cli(args) -> int:
    """Serve until SIGINT / SIGTERM (128 + signal); bad input: one line, exit 2."""
    return transport.run_program("hexftc ardupilot-physics", lambda: _Serve(args))
