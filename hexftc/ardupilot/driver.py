"""`hexftc ardupilot SCENARIO --out DIR`: ArduCopter SITL flies the scenario on our plant.

One process, one thread, lockstep: the loop answers ArduCopter's physics datagrams
(`sitl.ardupilot.physics.JsonPhysics`, the Plant) and, every 10 ms of physics time, runs the
ground station (`hexftc.ardupilot.flight`: boot, EKF, GUIDED, arm, take-off, hover, then the
scenario: t = 0 is the settled hover, commands as GUIDED position targets, rotor faults on the
plant unknown to ArduCopter). It writes what `hexftc sim` writes, from the same code:
  trace.npz     the plant's rows (`hexftc.outputs.trace.plant_row`, truth) every 3 ms of the
                scenario, with the controller columns ArduCopter has: pos_est_ned_m (its EKF,
                GLOBAL_POSITION_INT at 10 Hz, held), euler_est_rad (ATTITUDE at 10 Hz, turned to
                our body axes), pos_cmd_ned_m (the target sent), pos_ref_ned_m and
                vel_ref_ned_m_s (the paper's reference model eq. (6) run on those targets: the
                same reference the paper's controller is measured against), u_bar_cmd (its
                motor outputs as the plant's u_bar); lam_hat, nu_d, ... NaN (it has none)
  summary.json  `hexftc.analysis.metrics.summarize` (per fault event: altitude loss, drift,
                recovery, yaw rate, tilt, final error), ArduCopter's STATUSTEXTs, mode and
                arming changes in the events (those during the scenario in "failsafes"), per
                fault event the time to its first "Potential Thrust Loss" and the motor it
                named, and "arducopter": version, frame, motor map, the parameters hexftc set,
                the boot timeline, the physics link's counts
  figures/, report.md  `hexftc.analysis.make.make_all`
  arducopter.log ArduCopter's own output
Event times are scenario times (before the hover they are negative).

Exit codes: 0 the scenario ran to its end (crashed or not); 2 bad input (scenario, no or a
wrong binary, no parameter files, an airframe no ArduPilot frame fits, a port in use), one
line; 1 the flight could not go on (a phase timed out, ArduCopter died); 130 / 143 SIGINT /
SIGTERM (ArduCopter stopped first, then the files of what was flown).
"""

from __future__ import annotations

import argparse
import errno
import math
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

from hexftc import args as cli_args
from hexftc.analysis.metrics import format_summary, summarize
from hexftc.ardupilot import binary as apbin
from hexftc.ardupilot.flight import (
    TICK_S,
    Flight,
    FlightError,
    GroundStation,
    VersionError,
    ned_of_lat_lon,
)
from hexftc.model.rotation import euler_to_quat, quat_to_euler
from hexftc.outputs import provenance
from hexftc.outputs.trace import TraceRecorder, plant_row
from sitl.ardupilot import json_link
from sitl.ardupilot.frames import FrameError, frame_for
from sitl.ardupilot.motors import MotorOutput
from sitl.ardupilot.physics import INSTANCE_PORT_STEP, JsonPhysics, ground_plant, physics_port

ROW_PERIOD_S = 0.003  # trace rows, as hexftc sim's control period
GCS_PORT = 14570  # + 10 * instance: the ground station's UDP port (ArduCopter's SERIAL0)
RC_IN_PORT = 5501  # + 10 * instance: ArduPilot SITL binds it for RC input (all interfaces)
NO_PHYSICS_WALL_S = 30.0  # no datagram for this long (wall): ArduCopter hung
MAX_INSTANCE = 99
THRUST_LOSS_WINDOW_S = 15.0  # a "Potential Thrust Loss" this long after a fault is its answer
_NAN3, _NAN4 = (math.nan,) * 3, (math.nan,) * 4

# ArduPilot parameters hexftc sets on top of ArduPilot's autotest defaults, with the reason.
REASONS = {
    "FRAME_CLASS": "the airframe's frame (sitl.ardupilot.frames)",
    "FRAME_TYPE": "the airframe's frame (sitl.ardupilot.frames)",
    "MOT_PWM_MIN": "ESC model: pwm range (sitl/ardupilot/motors.py)",
    "MOT_PWM_MAX": "ESC model: pwm range",
    "MOT_SPIN_ARM": "ArduPilot's default, written out: the ESC model depends on it",
    "MOT_SPIN_MIN": "ArduPilot's default: the plant's idle speed omega_min",
    "MOT_SPIN_MAX": "ArduPilot's default: the plant's full speed omega_max",
    "MOT_THST_EXPO": "(w_max - w_min) / (w_max + w_min): ArduPilot's thrust curve is the "
    "plant's exactly (default 0.65)",
    "MOT_THST_HOVER": "the plant's hover u_bar, ArduCopter's starting estimate (it learns on)",
    "MOT_BAT_VOLT_MAX": "0: no battery-voltage compensation, the plant's motors do not sag",
    "MOT_YAW_HEADROOM": "AP_MotorsMatrix's setting for losing a motor on a hexa (default 200)",
    "ATC_RAT_RLL_IMAX": "AP_MotorsMatrix's setting for losing a motor on a hexa (default 0.5)",
    "ATC_RAT_PIT_IMAX": "AP_MotorsMatrix's setting for losing a motor on a hexa (default 0.5)",
    "ATC_RAT_YAW_IMAX": "AP_MotorsMatrix's setting for losing a motor on a hexa (the default)",
    "WP_YAW_BEHAVIOR": "0: hold the heading on GUIDED moves, as the scenario's yaw rate 0",
    "LOG_BACKEND_TYPE": "0: no dataflash log (the scratch directory goes; speed)",
}
MOTOR_LOSS = {"MOT_YAW_HEADROOM": 0, "ATC_RAT_RLL_IMAX": 1.0, "ATC_RAT_PIT_IMAX": 1.0,
              "ATC_RAT_YAW_IMAX": 0.5}  # fmt: skip


def ardupilot_parameters(motor_map, output: MotorOutput, vehicle, motor_loss: bool = True):
    """Every parameter hexftc sets (name -> value), in the file's order."""
    p = {"FRAME_CLASS": motor_map.frame.frame_class, "FRAME_TYPE": motor_map.frame.frame_type}
    p.update(output.parameters(hover_u_bar=float(vehicle.u_bar_hover)))
    p["MOT_BAT_VOLT_MAX"] = 0
    if motor_loss and motor_map.frame.n_motors >= 6:  # check_for_failed_motor: 6+ motors
        p.update(MOTOR_LOSS)
    p["WP_YAW_BEHAVIOR"] = 0
    p["LOG_BACKEND_TYPE"] = 0
    return p


class _Stop:
    """SIGINT / SIGTERM set `signum` (the loop stops ArduCopter, then the files)."""

    def __init__(self, install: bool = True) -> None:
        self.signum: int | None = None
        self._old: dict = {}
        self._install = install and threading.current_thread() is threading.main_thread()

    def __enter__(self):
        def on(signum, frame):  # noqa: ARG001
            if self.signum is None:
                self.signum = signum

        if self._install:
            self._old = {s: signal.signal(s, on) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def _port_free(port: int, host: str) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
        return True
    except OSError as exc:
        return exc.errno != errno.EADDRINUSE
    finally:
        s.close()


def _open_ports(plant, mmap, output, instance: int | None):
    """(instance, physics, ground station) with their sockets bound: the given instance (a
    busy port: ValueError, one line), or the first of 0..MAX_INSTANCE that is free."""
    tries = range(MAX_INSTANCE + 1) if instance is None else (instance,)
    why = ""
    for n in tries:
        rc_port = RC_IN_PORT + INSTANCE_PORT_STEP * n
        gcs_port = GCS_PORT + INSTANCE_PORT_STEP * n
        if not _port_free(rc_port, "0.0.0.0"):
            why = f"port {rc_port} (ArduPilot's RC input, instance {n}) is in use"
            continue
        try:
            phys = JsonPhysics(plant, mmap, output, physics_port(n))
        except OSError as exc:
            why = str(exc)
            continue
        try:
            return n, phys, GroundStation(gcs_port)
        except OSError as exc:
            phys.close()
            why = f"port {gcs_port}: {exc.strerror or exc}"
    if instance is None:
        why = f"no free ArduPilot instance 0..{MAX_INSTANCE} (last: {why})"
    raise ValueError(why)


class _Rows:
    """The trace rows of the scenario (module docstring), every ROW_PERIOD_S."""

    def __init__(self, scenario, flight: Flight, phys: JsonPhysics, t0_s: float) -> None:
        from hexftc.control.config import controller_config
        from hexftc.control.position import PositionLoop

        self.flight, self.phys, self.t0 = flight, phys, t0_s
        self.rec = TraceRecorder()
        self.ref = PositionLoop(controller_config(scenario).position)
        self.ref.reset(tuple(flight.x_c))
        self.next_t = 0.0
        self.last_t: float | None = None
        self.home = tuple(scenario.home_lla)
        self.back = json_link.BodyTurn(-phys.motor_map.yaw_offset_deg)  # ArduPilot's -> ours

    def _estimate(self):
        g = self.flight.gcs
        pos = _NAN3
        if g.global_position is not None:
            gp = g.global_position
            n, e = ned_of_lat_lon(self.home[0], self.home[1], gp.lat * 1e-7, gp.lon * 1e-7)
            pos = (n, e, -gp.relative_alt * 1e-3)
        eul = _NAN3
        if g.attitude is not None:
            a = g.attitude
            q_ap = euler_to_quat(a.roll, a.pitch, a.yaw)
            eul = quat_to_euler(self.back.quaternion(q_ap))
        return pos, eul

    def tick(self) -> None:
        p = self.phys.plant
        t = p.t_s - self.t0
        if t < self.next_t - 1e-9:
            return
        dt = ROW_PERIOD_S if self.last_t is None else t - self.last_t
        x_c = self.flight.x_c
        s = p.state_tuple()
        if self.last_t is not None:
            self.ref.step(x_c, s[0:3], s[3:6], dt)  # the reference model (6): x_d ignores x
        self.last_t, self.next_t = t, t + ROW_PERIOD_S
        ub = tuple(self.phys.u_bar)
        row = plant_row(p, t, ub)
        nan_lam = (math.nan,) * len(ub)  # no estimate: one NaN per rotor
        pos_est, eul_est = self._estimate()
        row.update(
            {
                "pos_est_ned_m": pos_est,
                "vel_est_ned_m_s": _NAN3,
                "pos_cmd_ned_m": tuple(x_c),
                "pos_ref_ned_m": tuple(self.ref.x_d),
                "vel_ref_ned_m_s": tuple(self.ref.v_d),
                "yaw_rate_cmd_rad_s": self.flight.yaw_rate_c,
                "gyro_rad_s": _NAN3,
                "omega_cmd_body_rad_s": _NAN3,
                "z_des_ned": _NAN3,
                "euler_est_rad": eul_est,
                "lam_hat": nan_lam,
                "lam_hat_nss": nan_lam,
                "lam_hat_no_nss": nan_lam,
                "nu_d": _NAN4,
                "nu_alloc": _NAN4,
                "u_bar_cmd": ub,
                "controller_step_us": math.nan,
            }
        )
        self.rec.append(row)


def thrust_loss_answers(summary_events: list, events: list) -> None:
    """Per fault event of the summary: the first "Potential Thrust Loss" within
    THRUST_LOSS_WINDOW_S after it (time, ArduPilot motor, our rotor, right or not)."""
    losses = [e for e in events if e.get("kind") == "thrust_loss"]
    for ev in summary_events:
        t0 = ev["t_s"]
        hit = next((e for e in losses if t0 <= e["t_s"] <= t0 + THRUST_LOSS_WINDOW_S), None)
        ev["thrust_loss_after_s"] = None if hit is None else hit["t_s"] - t0
        ev["thrust_loss_motor"] = None if hit is None else hit.get("motor")
        ev["thrust_loss_rotor"] = None if hit is None else hit.get("rotor")


def run(
    scenario,
    out_dir,
    *,
    binary=None,
    params_dir=None,
    instance: int | None = None,
    seed=None,
    motor_loss: bool = True,
    figures: bool = True,
    log=print,
    signals: bool = True,
) -> tuple[int, dict | None]:
    """Fly `scenario` with ArduCopter; (exit code, summary or None). Raises ArduPilotError /
    ValueError (bad input: the caller prints one line, exit 2) before anything starts.

    `out_dir` None: no files (a campaign case: the summary only). `instance` None: the first
    ArduPilot instance whose ports are free (workers of a campaign each take their own).
    `signals`: SIGINT / SIGTERM stop the flight in order (False where the caller owns them)."""
    bin_path = apbin.find_binary(binary)
    apbin.probe(bin_path)
    pdir = apbin.find_params(bin_path, params_dir)
    seed = scenario.seed if seed is None else int(seed)
    plant = ground_plant(scenario, seed)
    try:
        mmap = frame_for(plant.vehicle)
    except FrameError as exc:
        raise ValueError(f"{getattr(scenario, 'source', None) or scenario.name}: {exc}") from None
    output = MotorOutput.for_vehicle(plant.vehicle)
    params = ardupilot_parameters(mmap, output, plant.vehicle, motor_loss)
    out = None if out_dir is None else Path(out_dir)
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
            for name in ("trace.npz", "summary.json", "arducopter.log"):
                (out / name).unlink(missing_ok=True)
        except OSError as exc:
            raise ValueError(f"--out {out}: {exc.strerror or exc}") from None
    instance, phys, gcs = _open_ports(plant, mmap, output, instance)
    scratch = Path(tempfile.mkdtemp(prefix="hexftc-arducopter-"))
    parm = apbin.write_parm(scratch / "hexftc.parm", params, REASONS)
    defaults = [pdir / apbin.BASE_PARAMS]
    if mmap.frame.defaults_file and (pdir / mmap.frame.defaults_file).is_file():
        defaults.append(pdir / mmap.frame.defaults_file)
    defaults.append(parm)
    yaw_ap = scenario.initial_yaw_deg + mmap.yaw_offset_deg
    gcs_port = GCS_PORT + INSTANCE_PORT_STEP * instance
    cmd = apbin.command(bin_path, defaults, instance, gcs_port, scenario.home_lla, yaw_ap)
    rows: list[_Rows] = []
    flight = Flight(scenario, plant, gcs, mmap, mmap.frame)

    def start(t0_s: float) -> None:
        phys.schedule_faults(scenario.faults, t0_s)
        rows.append(_Rows(scenario, flight, phys, t0_s))
        rows[0].tick()  # the row at t = 0

    flight.on_start = start
    rc, error = 0, None
    wall0 = time.perf_counter()
    t_scn0 = None
    log_path = (scratch if out is None else out) / "arducopter.log"
    with _Stop(signals) as stop:
        ac = apbin.ArduCopter(cmd, scratch, log_path)
        try:
            next_tick, last_datagram = 0.0, time.monotonic()
            while stop.signum is None and flight.phase != "done":
                r = phys.exchange(0.5)
                if r == 0:
                    if not ac.alive():
                        raise FlightError(f"ArduCopter exited ({ac.proc.returncode}): "
                                          f"{ac.log_tail()}")  # fmt: skip
                    if time.monotonic() - last_datagram > NO_PHYSICS_WALL_S:
                        raise FlightError(f"no physics datagram for {NO_PHYSICS_WALL_S:g} s")
                    continue
                last_datagram = time.monotonic()
                t = plant.t_s
                if rows:
                    rows[0].tick()
                if t >= next_tick:
                    next_tick = t + TICK_S - 1e-9
                    flight.tick(t)
                    if flight.t0_s is not None and t_scn0 is None:
                        t_scn0 = time.perf_counter()
        except VersionError as exc:
            error, rc = str(exc), 2
        except FlightError as exc:
            error, rc = str(exc), 1
        finally:
            ac_rc = ac.stop(lambda: phys.exchange(0.05))
            gcs.close()
            phys.close()
            if out is None and error:
                error += f" (ArduCopter's last lines: {ac.log_tail()})"
            shutil.rmtree(scratch, ignore_errors=True)
    wall = time.perf_counter() - wall0
    interrupted = stop.signum is not None
    if interrupted:
        rc = 128 + stop.signum
    if error:
        log(f"hexftc ardupilot: {error}", file=sys.stderr)
    if not rows or len(rows[0].rec) == 0:
        if not error and not interrupted:
            log("hexftc ardupilot: no scenario flown", file=sys.stderr)
        return (rc or 1), None
    tr = rows[0].rec.arrays()
    t0 = flight.t0_s
    events = sorted(({**e, "t_s": e["t_s"] - t0} for e in flight.events), key=lambda e: e["t_s"])
    sim_time = float(tr["t_s"][-1])
    meta = {
        "scenario": scenario.name,
        "seed": seed,
        "allocator": "arducopter",
        "nss": False,
        "estimator_mode": "arducopter",
        "crashed": bool(plant.crashed),
        "wall_time_s": wall,
        "realtime_factor": (
            sim_time / (time.perf_counter() - t_scn0) if t_scn0 and sim_time > 0 else None
        ),
        "events": events,
    }
    if plant.crashed:
        meta["crash"] = [
            {**e, "t_s": e["t_s"] - t0} for e in plant.events if e.get("kind") == "crash"
        ][:1]
    summary = summarize(tr, scenario, meta)
    thrust_loss_answers(summary["events"], events)
    summary["arducopter"] = {
        "binary": str(bin_path),
        "version": flight.version,
        "frame": mmap.as_dict(),
        "motor_of_rotor": list(mmap.motor_of_rotor),
        "parameters": params,
        "defaults_files": [str(d) for d in defaults[:-1]],
        "timeline_s": {k: v - t0 for k, v in flight.timeline.items()},
        "hover_start_physics_s": t0,
        "physics": {**phys.stats, "frame_rate_hz": phys.frame_rate_hz},
        "stopped_by": ac.stopped_by,
        "exit_code": ac_rc,
        "error": error,
        "interrupted": interrupted,
    }
    summary["provenance"] = provenance.collect(scenario, seed, None)
    summary["arducopter"]["instance"] = instance
    if out is None:
        return rc, summary
    from hexftc.sim import write_run

    write_run(out, tr, summary)
    log(format_summary(summary))
    if figures and not interrupted:
        from hexftc.analysis.make import make_all

        make_all(out, vehicle=scenario.vehicle)
    return rc, summary


def add_arguments(p: argparse.ArgumentParser) -> None:
    cli_args.add_scenario(p, optional=False)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--arducopter",
        default=None,
        metavar="BIN",
        help=f"ArduCopter SITL binary (default: ${apbin.ENV_BINARY}, else "
        "../shared/ardupilot/arducopter beside the repository)",
    )
    p.add_argument(
        "--ardupilot-params",
        default=None,
        metavar="DIR",
        help="ArduPilot's default parameter files (copter.parm, ...; default: params/ beside "
        "the binary, or the clone's Tools/autotest/default_params)",
    )
    p.add_argument(
        "--instance",
        type=int,
        default=None,
        help="ArduPilot's -I N: physics port 9002 + 10 N, ground station 14570 + 10 N "
        "(default: the first N whose ports are free)",
    )
    p.add_argument("--seed", type=cli_args.seed, default=None, help="override the scenario's")
    p.add_argument(
        "--stock-motor-loss",
        action="store_true",
        help="leave MOT_YAW_HEADROOM and ATC_RAT_*_IMAX at ArduPilot's defaults",
    )
    p.add_argument("--no-figures", action="store_true", help="do not draw figures and report")
    p.add_argument(
        "--netns",
        action="store_true",
        help="fly in a network namespace of its own (Linux, unprivileged): ArduPilot's UDP "
        "sockets on every interface (RC input, physics) are out of reach from outside",
    )


def run_cli(args) -> int:
    import os

    from hexftc.scenario import ScenarioError, load_scenario

    prog = "hexftc ardupilot"
    if args.netns:
        if not os.environ.get(apbin.NETNS_ENV):
            why = apbin.netns_problem()
            if why is not None:
                print(f"{prog}: {why}", file=sys.stderr)
                return 2
            apbin.reexec_in_netns(getattr(args, "argv", None) or sys.argv[1:])
        apbin.loopback_up()
    try:
        scenario = load_scenario(args.scenario)
        if args.instance is not None and not 0 <= args.instance <= MAX_INSTANCE:
            raise ValueError(f"--instance {args.instance}: must be 0..{MAX_INSTANCE}")
        rc, _ = run(
            scenario,
            args.out,
            binary=args.arducopter,
            params_dir=args.ardupilot_params,
            instance=args.instance,
            seed=args.seed,
            motor_loss=not args.stock_motor_loss,
            figures=not args.no_figures,
        )
    except (OSError, ScenarioError, ValueError) as exc:  # ArduPilotError, PortError too
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    return rc
