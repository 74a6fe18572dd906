"""`hexftc companion`: the controller as a MAVLink 2 onboard computer (sysid 1, compid 191).

Thin shell around `hexftc.control.controller.Controller` (built by the same `build_controller` as
`hexftc sim`). Receives HIGHRES_IMU, ATTITUDE, GLOBAL_POSITION_INT and
SET_POSITION_TARGET_LOCAL_NED from the plant (which also routes a ground station's), runs one
controller step per sensor sample and answers each HIGHRES_IMU with an ACTUATOR_OUTPUT_STATUS
carrying the same time_usec. Two IMUs: HIGHRES_IMU `id` 1 (the second IMU, sent first) is kept
and handed to the step of the `id` 0 sample of the same time_usec (the primary paces the loop:
one step per period); the controller's vote chooses the IMU it flies.

- lockstep: every sample is stepped, in order; a resent sample (same time_usec) gets the same
  answer again without a second step, so runs are deterministic;
- real time: the sensor clock (a sample every 3 ms) drives the loop; each step's deadline is
  the next period after the sample's arrival. Overruns (answer later than the deadline), samples
  skipped because the loop fell behind, step time and period jitter are counted and reported.

It never sends a non-finite or out-of-range command (a bad controller output is replaced by the
last good one and counted). Telemetry (simulation-time decimated, 10 Hz): NAMED_VALUE_FLOAT
LAM1..LAMN (lam_hat, N the vehicle's rotors), POSITION_TARGET_LOCAL_NED (x_d, v_d); STATUSTEXT
when a rotor's detection
flag (lam_hat below lambda_TH) changes and for each controller event (`Controller.events`: GPS
lost, glitch, landing, ...; also in the stats file, key "events"); HEARTBEAT 1 Hz.
"""

from __future__ import annotations

from hexftc.model import startup  # noqa: F401 - first: its start-up without GC passes

# isort: split
import argparse
import math
import select
import sys
import time

from hexftc import args as cli_args
from hexftc.companion.factory import load as load_factory
from hexftc.companion.params import CompanionParams
from hexftc.control.config import ALLOCATOR_NAMES
from hexftc.link import security, transport, wire
from hexftc.link.gcpacer import GcPacer
from hexftc.link.runstats import IntervalStats, RunningStats
from hexftc.outputs import provenance
from hexftc.outputs.files import close_outputs

m2 = wire.mavlink2
TELEMETRY_PERIOD_US = 100_000  # LAM1..LAMN and POSITION_TARGET_LOCAL_NED, simulation time
ACCEPTED_TARGET_COMPONENTS = (0, wire.COMPID_PLANT, wire.COMPID_COMPANION)
# Sample packets taken raw (no pymavlink objects): the plant's 333 Hz datagram.
RAW_IDS = frozenset({wire.HIGHRES_IMU_ID, wire.ATTITUDE_ID, wire.GLOBAL_POSITION_INT_ID})
# The longest wait for a datagram (then heartbeat, idle checks, a stop request), s. Lockstep:
# the socket blocks in recvfrom with this kernel timeout, one datagram per call (the plant
# sends one per period): one system call per received datagram instead of select + recvfrom
# + the recvfrom that finds the socket empty.
IDLE_WAIT_S = 0.2
EVENT_SEVERITY = {
    "critical": m2.MAV_SEVERITY_CRITICAL,
    "warning": m2.MAV_SEVERITY_WARNING,
    "notice": m2.MAV_SEVERITY_NOTICE,
    "info": m2.MAV_SEVERITY_INFO,
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    cli_args.add_scenario(p, what=": vehicle and [controller] only")
    cli_args.add_mode(p)
    cli_args.add_port_base(p)
    cli_args.add_controller_overrides(p, ALLOCATOR_NAMES)
    p.add_argument("--trace", default=None, help="stream controller trace rows (.npy) here")
    p.add_argument("--stats", default=None, help="write loop statistics (.json) here")
    p.add_argument(
        "--idle-exit",
        type=float,
        default=30.0,
        help="exit after this long without a sensor sample once started, s",
    )
    cli_args.add_signing_key(p)
    cli_args.add_factory(p)


class CompanionNode:
    """Companion process state; `run()` is the main loop."""

    def __init__(self, args, factory=None) -> None:
        self.f = factory or load_factory(args.factory)
        self.scenario = self.f.load_scenario(args.scenario)
        overrides = {"allocator": args.allocator, "nss": args.nss, "shadow_estimator": True}
        self.ctrl = self.f.build_controller(self.scenario, overrides)
        vehicle = getattr(self.scenario, "vehicle", None)  # the rotors the plant flies
        self.n_rotors = int(getattr(self.ctrl, "n_rotors", getattr(vehicle, "n_rotors", 6)))
        self.provenance = provenance.controller_part(getattr(self.ctrl, "cfg", None))
        warm = getattr(self.f, "warm_up", None)  # kernels loaded before the first heartbeat
        self.warm_up_s = warm(self.scenario) if warm is not None else 0.0
        self.lockstep = bool(args.lockstep)
        self.args = args
        self.mav = wire.make_mav(wire.SYSID, wire.COMPID_COMPANION)
        base = int(args.port_base)
        self.sock = transport.udp_socket(base + 1)
        self.plant_addr = ("127.0.0.1", base)
        self.parser = wire.DatagramParser()
        # Peer, ids, signing, sample times (hexftc.link.security); drops counted.
        key = security.load_signing_key(getattr(args, "signing_key", None))
        security.sign_outgoing(self.mav, key, security.LINK_ID_COMPANION)
        self.gate = security.companion_plant_gate(base, self.lockstep, key, self._security_report)
        self.link = transport.LinkStats()
        self.trace = self.f.TraceRecorder(args.trace) if args.trace else None  # streamed
        # Flat trace rows (no dict per period) where the factory offers them: written in place
        # (`controller_writer`, compiled) or as values (`controller_values`).
        self._trace_values = getattr(self.f, "controller_values", None)
        self._trace_write = None
        if self.trace is not None and self._trace_values is not None:
            self.trace.layout = self.f.controller_layout(self.n_rotors)
            writer = getattr(self.f, "controller_writer", None)
            self._trace_write = writer(self.ctrl) if writer is not None else None
        self.stop = False
        self.dropped: dict[str, int] = {}
        self.att = None
        self.gps = None
        self.imu1 = None  # IMU 1's latest sample (HIGHRES_IMU id 1): stepped with IMU 0's
        self.last_t_us = -1
        self.last_packet = None  # answer to the last stepped sample (resent on duplicates)
        self.u_good = None
        self.guarded = 0
        self.step_errors = 0
        self.steps = 0
        self.overruns = 0
        self.skipped = 0
        self.step_s = RunningStats()  # bounded: statistics only, not the samples
        self.start_wall = IntervalStats()  # the periods between step starts
        self.detected = _flags(getattr(self.ctrl, "detected", [False] * self.n_rotors))
        flags = getattr(self.ctrl, "detected_flags", None)  # no array per period if it has it
        self._detected_flags = flags if flags is not None else lambda: _flags(self.ctrl.detected)
        self.next_telemetry_us = 0
        self.events_sent = 0  # controller events already sent as STATUSTEXT
        self.next_hb_wall = 0.0
        self.last_rx_wall = time.monotonic()
        self.started = False
        self.held = False  # the plant holds the motors (disarmed / landed): hold the loops
        self.events: list[dict] = []
        self.params = CompanionParams(self)
        self.gc = None  # GcPacer while the loop runs
        self.cpu0 = None

    def _drop(self, why: str) -> None:
        self.dropped[why] = self.dropped.get(why, 0) + 1

    def _security_report(self, text: str) -> None:
        print(f"companion: {text}", file=sys.stderr)
        self.statustext(f"companion: {text}", m2.MAV_SEVERITY_WARNING)

    def send(self, packets: list[bytes]) -> None:
        try:
            self.sock.sendto(b"".join(packets), self.plant_addr)
        except OSError:
            self._drop("send_error")

    def statustext(self, text: str, severity: int = m2.MAV_SEVERITY_INFO) -> None:
        self.send(wire.statustext_packets(self.mav, severity, text))

    def heartbeat_if_due(self) -> None:
        now = time.monotonic()
        if now >= self.next_hb_wall:
            self.next_hb_wall = now + 1.0
            hb = self.mav.heartbeat_encode(
                m2.MAV_TYPE_ONBOARD_CONTROLLER, m2.MAV_AUTOPILOT_INVALID, 0, 0, m2.MAV_STATE_ACTIVE
            )
            self.send([wire.pack(self.mav, hb)])

    # ------------------------------------------------------------ input

    def handle(self, msg) -> bool:
        """Apply one message; True if it is a new HIGHRES_IMU to step on."""
        t = msg.get_type()
        try:
            if t == "HIGHRES_IMU":
                if getattr(msg, "id", 0) == 1:  # the second IMU: kept for IMU 0's step
                    self.imu1 = wire.msg_to_imu(msg)
                    return False
                self.imu = wire.msg_to_imu(msg)
                return True
            if t == "ATTITUDE":
                self.att = wire.msg_to_attitude(msg)
            elif t == "GLOBAL_POSITION_INT":
                self.gps = wire.msg_to_gps(msg)
            elif t == "HEARTBEAT":
                h = msg.get_header()
                if (h.srcSystem, h.srcComponent) == (wire.SYSID, wire.COMPID_PLANT):
                    armed = msg.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED
                    self.held = not armed or msg.system_status == m2.MAV_STATE_STANDBY
            elif t.startswith("PARAM_"):
                self.params.handle(msg)
            elif t == "SET_POSITION_TARGET_LOCAL_NED":
                if msg.target_system not in (0, wire.SYSID) or (
                    msg.target_component not in ACCEPTED_TARGET_COMPONENTS
                ):
                    self._drop("unknown_target")
                    return False
                pos, yaw_rate = wire.msg_to_position_target(msg)
                self.ctrl.set_position_command(pos, yaw_rate)
        except wire.MavlinkInputError:
            self._drop(f"bad_{t.lower()}")
        return False

    def handle_raw(self, item) -> bool:
        """`handle` of a raw sample packet (`RAW_IDS`: the parser's tuple, no message object)."""
        msg_id, values = item[0], item[1]
        try:
            if msg_id == wire.HIGHRES_IMU_ID:
                if values[wire.IMU_INSTANCE] == 1:  # the second IMU: kept for IMU 0's step
                    self.imu1 = wire.imu_from_values(values)
                    return False
                self.imu = wire.imu_from_values(values)
                return True
            if msg_id == wire.ATTITUDE_ID:
                self.att = wire.attitude_from_values(values)
            elif msg_id == wire.GLOBAL_POSITION_INT_ID:
                self.gps = wire.gps_from_values(values)
        except wire.MavlinkInputError:
            self._drop(f"bad_{wire.RAW_NAMES[msg_id].lower()}")
        return False

    # ------------------------------------------------------------ step

    def step(self, imu, rx_wall: float) -> None:
        """One controller step on `imu`; answers with ACTUATOR_OUTPUT_STATUS(time_usec)."""
        t0 = time.perf_counter()
        hold = getattr(self.ctrl, "hold", None) if self.held else None
        imu1 = self.imu1 if self.imu1 is not None and self.imu1.time_us == imu.time_us else None
        try:
            if imu1 is None:  # one IMU (and controller stand-ins that know of one only)
                u = (hold or self.ctrl.command)(imu, self.att, self.gps)
            else:
                u = (hold or self.ctrl.command)(imu, self.att, self.gps, imu1)
            if len(u) != self.n_rotors or not all(map(math.isfinite, u)):
                raise ValueError(f"controller output {u!r}")
        except Exception as exc:  # noqa: BLE001 - a bad step must not reach the motors
            self.step_errors += 1
            if self.step_errors <= 3:
                print(f"companion: step at {imu.time_us} us failed: {exc!r}", file=sys.stderr)
            u = None
        self.gps = None  # each fix goes to the controller once
        if u is None:
            u = self.u_good if self.u_good is not None else [0.0] * self.n_rotors
        else:
            clipped = [min(1.0, max(0.0, x)) for x in u]
            if clipped != u:
                self.guarded += 1
            u = clipped
            self.u_good = u
        pkt = wire.pack_u_bar_unit(self.mav, imu.time_us, u)  # clipped above, or u_good
        self.send([pkt])
        t_sent = time.perf_counter()
        self.last_packet = pkt
        self.last_t_us = imu.time_us
        self.steps += 1
        # Learning, trace and telemetry after the command is out: they overlap the plant's step.
        try:
            self.ctrl.learn()
        except Exception as exc:  # noqa: BLE001 - keep flying on the last lam_hat
            self.step_errors += 1
            if self.step_errors <= 3:
                print(f"companion: learn at {imu.time_us} us failed: {exc!r}", file=sys.stderr)
        t2 = time.perf_counter()
        self.step_s.append(t2 - t0)  # the whole period's work (command + learn)
        if not self.lockstep:
            self.start_wall.append(t0)
            if t_sent - rx_wall > wire.PERIOD_US * 1e-6:  # the answer was late
                self.overruns += 1
        if self.trace is not None:
            if self._trace_write is not None:
                self._trace_write(self.trace.next_row(), imu.time_us * 1e-6)
            elif self._trace_values is not None:
                self.trace.append_values(self._trace_values(self.ctrl, imu.time_us * 1e-6))
            else:
                self.trace.append(self.f.controller_row(self.ctrl, imu.time_us * 1e-6))
        self.telemetry(imu.time_us)

    def send_events(self) -> None:
        """The controller's new events (GPS lost, landing, ...) as STATUSTEXT."""
        events = getattr(self.ctrl, "events", ())
        while self.events_sent < len(events):
            e = events[self.events_sent]
            self.events_sent += 1
            sev = EVENT_SEVERITY.get(e.get("severity"), m2.MAV_SEVERITY_WARNING)
            self.statustext(f"companion: {e.get('detail', e.get('kind'))}", sev)

    def telemetry(self, t_us: int) -> None:
        self.send_events()
        det = self._detected_flags()  # every step: detections as they change
        if det != self.detected:
            for i, (a, b) in enumerate(zip(self.detected, det, strict=True)):
                if a != b:
                    lam = float(self.ctrl.lam_hat[i])
                    what = "below" if b else "back above"
                    self.statustext(
                        f"companion: rotor {i + 1} {what} lambda_TH (lam_hat {lam:.2f})",
                        m2.MAV_SEVERITY_WARNING if b else m2.MAV_SEVERITY_NOTICE,
                    )
            self.detected = det
        if t_us < self.next_telemetry_us:
            return
        self.next_telemetry_us = t_us + TELEMETRY_PERIOD_US
        mav, ms = self.mav, t_us // 1000
        pk = [
            wire.pack(mav, mav.named_value_float_encode(ms, f"LAM{i + 1}".encode(), float(v)))
            for i, v in enumerate(self.ctrl.lam_hat)
        ]
        x_d, v_d = tuple(self.ctrl.x_d), tuple(self.ctrl.v_d)
        if all(math.isfinite(x) for x in x_d + v_d):
            mask = (
                m2.POSITION_TARGET_TYPEMASK_AX_IGNORE
                | m2.POSITION_TARGET_TYPEMASK_AY_IGNORE
                | m2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                | m2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
            )
            pt = mav.position_target_local_ned_encode(
                ms, m2.MAV_FRAME_LOCAL_NED, mask, *x_d, *v_d, 0.0, 0.0, 0.0, 0.0, 0.0
            )
            pk.append(wire.pack(mav, pt))
        self.send(pk)

    # ------------------------------------------------------------ loop

    def run(self) -> int:
        self.cpu0 = time.process_time()  # from the loop's start (stats: cpu_time_s)
        self.gc = GcPacer()
        try:
            return self._loop()
        finally:
            self.gc.close()

    def _loop(self) -> int:
        if self.lockstep:  # one datagram per period: recvfrom waits itself (no select)
            transport.set_blocking_timeout(self.sock, IDLE_WAIT_S)
        while not self.stop:
            self.heartbeat_if_due()
            if self.lockstep:
                batch = transport.recv_one(self.sock)
            else:
                try:
                    r, _, _ = select.select([self.sock], [], [], IDLE_WAIT_S)
                except InterruptedError:
                    continue
                batch = transport.recv_all(self.sock) if r else []
            now = time.monotonic()
            if not batch:
                if self.started and now - self.last_rx_wall > self.args.idle_exit:
                    print("companion: plant silent, exiting", file=sys.stderr)
                    return 0
                if self.trace is not None:
                    self.trace.flush()  # idle: nothing is left only in memory
                continue
            rx_wall = time.perf_counter()
            self.last_rx_wall = now
            pending = None  # real time: newest sample of this batch
            for msg, _ in transport.admitted(batch, self.parser, self.gate, RAW_IDS):
                if type(msg) is tuple:  # a sample packet, raw (the hot path)
                    self.link.on_seq(msg[2], msg[3], msg[4])
                    if not self.handle_raw(msg):
                        continue
                else:
                    self.link.on_message(msg)
                    if not self.handle(msg):
                        continue
                imu = self.imu
                self.started = True
                if imu.time_us == self.last_t_us and self.last_packet is not None:
                    # resent sample: same answer (re-signed if signing)
                    self.send(security.fresh(self.mav, [self.last_packet]))
                elif imu.time_us < self.last_t_us:
                    self._drop("old_sample")
                elif self.att is None:
                    self._drop("no_attitude_yet")
                elif self.lockstep:
                    self.step(imu, rx_wall)
                else:
                    if pending is not None:
                        self.skipped += 1
                    pending = imu
            if pending is not None:
                self.step(pending, rx_wall)
            self.gc.tick()  # answer sent: the idle part of the period
            if self.trace is not None:
                self.trace.tick()  # one slice of trace streaming
        return 0

    def stats(self) -> dict:
        d = {
            "mode": "lockstep" if self.lockstep else "realtime",
            "warm_up_s": self.warm_up_s,
            "steps": self.steps,
            "cpu_time_s": time.process_time() - self.cpu0 if self.cpu0 is not None else None,
            "from_plant": self.link.as_dict(),
            "bad_packets": self.parser.bad,
            "dropped": dict(self.dropped),
            "security": {"plant_link": self.gate.as_dict()},
            "guarded_commands": self.guarded,
            "step_errors": self.step_errors,
            "step_time_ms": self.step_s.summary_ms(),
            "gc_collections": list(self.gc.collections) if self.gc is not None else None,
            "allocator": getattr(getattr(self.ctrl, "cfg", None), "allocator", None),
            "nss": getattr(getattr(self.ctrl, "cfg", None), "nss", None),
            "provenance": self.provenance,  # launch moves it into summary.json's provenance
            # GCS commands (its own), GPS lost, landing, ... (the controller's)
            "events": list(self.events) + list(getattr(self.ctrl, "events", ())),
        }
        if not self.lockstep:
            per = self.start_wall
            d["overruns"] = self.overruns
            d["skipped_samples"] = self.skipped
            d["period_ms"] = per.summary_ms()
            d["period_jitter_ms"] = per.std * 1e3 if per.n else None
        return d

    def close(self) -> None:
        """Complete files whatever stopped the run: each step runs even if one before failed."""
        close_outputs("companion", self.trace, self.args.stats, self.stats, [self.sock.close])


def _flags(detected) -> tuple:
    """Detection flags as a tuple of bools (a numpy array through `tolist`: 2x faster)."""
    tolist = getattr(detected, "tolist", None)
    return tuple(tolist()) if tolist is not None else tuple(bool(x) for x in detected)


def run_cli(args) -> int:
    """0 after a clean stop or plant silence, 2 bad input (one line: scenario, [controller],
    port, key file), 128 + signal when stopped by SIGINT / SIGTERM."""
    paths = (args.trace, args.stats)
    return transport.run_shell(
        "hexftc companion", args, CompanionNode, paths, security.refuse_bad_key
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="hexftc companion", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run_cli(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
