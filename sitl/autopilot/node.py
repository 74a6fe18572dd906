"""`hexftc plant`: the plant + sensors as a MAVLink 2 vehicle (sysid 1, compid 1; HEARTBEAT type
by its rotor count: HEXAROTOR for the Firefly, OCTOROTOR, QUADROTOR, ...).

Thin shell around `sitl.plant.Plant` and `sitl.sensors.SensorSuite` (built by the same
`build_plant` as `hexftc sim`). Every 3 ms of simulation time it sends GLOBAL_POSITION_INT (when
the GPS yields a fix), ATTITUDE and HIGHRES_IMU (the second IMU's, `id` 1, then the primary's,
`id` 0, last) to the companion in one datagram, and applies the u_bar of the
ACTUATOR_OUTPUT_STATUS it gets back.

- lockstep (default): time advances one period only when the ACTUATOR_OUTPUT_STATUS whose
  time_usec equals the last HIGHRES_IMU time_usec has arrived (the sensor datagram is resent if
  the answer is lost), so a run is deterministic and the loop is identical to `hexftc sim`;
- real time: a 1 ms wall-clock loop steps the plant with the latest command (zero-order hold).

Also the vehicle's MAVLink face: ground-station telemetry (ports as PX4/ArduPilot SITL:
udp:127.0.0.1:14550 by default), routing GCS <-> companion by target system/component, the
PARAM protocol (`params`), commands (`commands`: arming, modes, takeoff, land, return,
reposition, MAV_CMD_INJECT_FAILURE, REQUEST_MESSAGE, ...), the mission protocol (`mission`),
the navigator (`navigator`: modes and missions turned into position targets for the companion;
disarmed or landed, the motors are held at zero), scenario faults and commands (commands are
sent to the companion as SET_POSITION_TARGET_LOCAL_NED, faults never: the companion must find
them itself), and a .tlog of every message both ways.
"""

from __future__ import annotations

from hexftc.model import startup  # noqa: F401 - first: its start-up without GC passes

# isort: split
import argparse
import importlib
import math
import sys
import time

import numpy as np

from hexftc import args as cli_args
from hexftc.link import security, transport, wire
from hexftc.link.gcpacer import GcPacer
from hexftc.link.runstats import RunningStats
from hexftc.model.geodesy import LocalFrame
from hexftc.outputs import provenance
from hexftc.outputs.files import close_outputs
from hexftc.scenario.config import FailsafeConfig
from hexftc.scenario.timeline import CRASH_GRACE_S
from sitl.autopilot import mission as mission_protocol
from sitl.autopilot.commands import Commands
from sitl.autopilot.companion_link import CompanionLink
from sitl.autopilot.failsafe import Failsafe
from sitl.autopilot.ftp import PlantFtp
from sitl.autopilot.landing import LandingMonitor
from sitl.autopilot.navigator import Navigator
from sitl.autopilot.params import PlantParams
from sitl.autopilot.record import PlantRecord, plant_stats
from sitl.autopilot.routing import Router
from sitl.autopilot.scenario_driver import ScenarioDriver, mission_items, nav_settings
from sitl.autopilot.telemetry import Telemetry
from sitl.battery import Battery

m2 = wire.mavlink2
PERIOD_S = wire.PERIOD_US * 1e-6
SUBSTEP_US = 1000  # real-time plant step, us
SENSOR_SPIN_S = 0.00015  # real time: the last 0.15 ms before a sensor tick polled, not slept
ANSWER_WAIT_S = 0.0005  # real time: how long a sensor tick waits for its answer (wall)
TIMER_SLACK_NS = 1000  # real time: the kernel's timer slack for this process (default 50 us)
RESEND_AFTER_S = 0.2  # lockstep: resend the sensor datagram if unanswered this long (wall)
GCS_BATCH_S = 0.002  # ground-station packets wait at most this long (wall) to share a datagram
# Lockstep: the companion link's socket blocks in recvfrom (one system call per answer, no
# select) up to LOCKSTEP_WAIT_S; the ground-station socket is read every GCS_POLL_PERIODS
# periods while the companion computes (off the critical path), and at every wait longer than
# GCS_STALL_S (the companion late or gone: ground stations are still served at once).
LOCKSTEP_WAIT_S = 0.02
GCS_POLL_PERIODS = 4
GCS_STALL_S = 0.005


def add_arguments(p: argparse.ArgumentParser) -> None:
    cli_args.add_scenario(p)
    cli_args.add_mode(p)
    cli_args.add_port_base(p)
    cli_args.add_gcs(p, transport.DEFAULT_GCS_URL)
    cli_args.add_run_overrides(p)
    p.add_argument("--tlog", default=None, help="write every message both ways here")
    p.add_argument("--trace", default=None, help="stream plant trace rows (.npy) here")
    p.add_argument("--stats", default=None, help="write link statistics (.json) here")
    p.add_argument("--start-timeout", type=float, default=60.0, help="wait for companion, s")
    p.add_argument("--link-timeout", type=float, default=20.0, help="lockstep: give up, s")
    cli_args.add_signing_key(p)
    cli_args.add_failsafe(p)
    cli_args.add_factory(p)


def _gcs_addresses(urls) -> list[tuple[str, int]]:
    if urls is None:
        urls = [transport.DEFAULT_GCS_URL]
    return [transport.parse_udp_url(u) for u in urls if u.lower() != "none"]


class PlantNode:
    """The plant process: its sockets, plant and sensors, and the loops (`run()`: sample, send,
    wait for the answer, step). The rest is wired here and lives apart: `router` (what arrives
    and where it goes), `link` (the lockstep answer books), `scenario_driver` (timeline and
    navigator), `record` (tlog, trace, events, statistics), `telemetry`, `command_handler`,
    `mission`, `params`, `ftp`, `failsafe`, `landing`; they reach each other through it."""

    def __init__(self, args, factory=None) -> None:
        self.f = factory or importlib.import_module(args.factory or "sitl.factory")
        self.scenario = self.f.load_scenario(args.scenario)
        sc = self.scenario
        self.seed = sc.seed if args.seed is None else int(args.seed)
        self.plant, self.sensors = self.f.build_plant(sc, self.seed)
        self.n_rotors = _rotor_count(self.plant, sc)
        v = getattr(self.plant, "vehicle", None)
        self.vehicle_kind = v.kind if v is not None else f"{self.n_rotors}-rotor stand-in"
        self.zero_u = (0.0,) * self.n_rotors  # disarmed / landed: idle, whatever the companion says
        self.provenance = provenance.plant_part(sc, self.seed)
        warm = getattr(self.f, "warm_up", None)  # kernels loaded before the first period
        self.warm_up_s = warm(sc) if warm is not None else 0.0
        self.lockstep = bool(args.lockstep)
        self.duration_s = float(sc.duration_s if args.duration is None else args.duration)
        if not (math.isfinite(self.duration_s) and self.duration_s >= 0):
            raise ValueError(f"--duration = {self.duration_s!r} must be >= 0")
        self.home_lla = tuple(sc.home_lla)
        self.home_frame = LocalFrame(*self.home_lla)  # ground-station position telemetry
        # One encoder per link, so each receiver sees a gap-free sequence (loss counting).
        self.mav = wire.make_mav(wire.SYSID, wire.COMPID_PLANT)  # ground-station link
        self.mav_c = wire.make_mav(wire.SYSID, wire.COMPID_PLANT)  # companion link
        base = int(args.port_base)
        self.sock_c = transport.udp_socket(base)  # companion link
        self.sock_g = transport.udp_socket(base + 2)  # ground stations
        self.dropped: dict[str, int] = {}
        self.link = CompanionLink(self.sock_c, ("127.0.0.1", base + 1), self.drop)
        self.send_companion = self.link.send
        self.gcs_peers = _gcs_addresses(args.gcs)
        self.gcs_out = transport.Outbox(
            self.sock_g, self.gcs_peers, GCS_BATCH_S, lambda: self.drop("send_gcs_error")
        )
        self.parser_c, self.parser_g = wire.DatagramParser(), wire.DatagramParser()
        # Peer, ids, signing, command times (hexftc.link.security); drops counted per link.
        key = security.load_signing_key(getattr(args, "signing_key", None))
        security.sign_outgoing(self.mav, key, security.LINK_ID_PLANT_GCS)
        security.sign_outgoing(self.mav_c, key, security.LINK_ID_PLANT_COMPANION)
        self.gate_c = security.plant_companion_gate(base, key, self._security_report)
        self.gate_g = security.plant_gcs_gate(key, self._security_report)
        self.stats_c, self.stats_g = transport.LinkStats(), transport.LinkStats()
        self.record = PlantRecord(args.tlog, args.trace, self.f)
        self.tlog, self.trace, self.events = self.record.tlog, self.record.trace, self.record.events
        self.args = args
        self.stop = False
        self.u_bar = tuple(float(x) for x in _hover_u_bar(self.plant))
        self.tick_late_s = RunningStats(over=(1e-3,))
        self.companion_seen = False
        self.last_gps = None
        self.gps_ned = None  # the last fix, NED about the origin (the navigator's position)
        self.t_us = 0
        self.battery = Battery()
        p0 = tuple(float(x) for x in sc.initial_position_ned_m)
        self.navigator = Navigator(
            p0,
            on_ground=bool(getattr(self.plant, "on_ground", False)),
            armed=bool(getattr(sc, "armed", True)),
            ground_z_m=float(getattr(self.plant, "ground_z_m", 0.0)),
            to_ned=self.home_frame.to_ned,
            home_alt_amsl_m=self.home_lla[2],
            settings=nav_settings(sc),
        )
        self.mission = mission_protocol.MissionProtocol(self.mav, self.navigator, self.home_frame)
        items = mission_items(self.home_frame, sc)
        if items:
            self.navigator.set_mission(items)
        self.params = PlantParams(self)
        self.ftp = PlantFtp(self)  # MAVLink FTP: @PARAM/param.pck, NAKs for the rest
        self.command_handler = Commands(self)
        self.telemetry = Telemetry(self)
        vehicle = getattr(self.plant, "vehicle", None)  # None: a stand-in plant, report only
        self.failsafe = Failsafe(self, _failsafe_config(sc, args), vehicle)
        # The one land detector of every landing path (sensors and the applied command only).
        self.landing = LandingMonitor(
            vehicle, self.failsafe.land_detector_settings(), landed=self.navigator.landed
        )
        # State latched at the last control period (what the companion and the motors obey).
        self.armed_tick = self.navigator.armed
        self.engaged_tick = True  # the companion's initial assumption: told at t = 0 if not
        self.mode_tick = self.navigator.mode
        self.u_applied = self.u_bar
        self.router = Router(self)  # what arrives, and where it goes
        self.poll = self.router.poll
        self.scenario_driver = ScenarioDriver(self, sc)  # as `hexftc sim` steps its timeline
        self.wall0 = time.perf_counter()
        self.cpu0 = time.process_time()  # the flight's CPU time from its start (stats)
        self.gc = None  # GcPacer while the loop runs
        self.exit_reason = "running"

    # ------------------------------------------------------------ sending / logging

    def pack(self, msg, mav=None) -> bytes:
        buf = wire.pack(mav or self.mav, msg)
        self.record.log(buf)
        return buf

    def send_gcs(self, packets: list[bytes]) -> None:
        """To the ground stations, batched (`transport.Outbox`: sent within GCS_BATCH_S)."""
        self.gcs_out.put(packets, time.perf_counter())

    def statustext(self, text: str, severity: int = m2.MAV_SEVERITY_INFO) -> None:
        """To the ground stations only (never to the companion); chunked beyond 50 bytes."""
        pk = wire.statustext_packets(self.mav, severity, text)
        for b in pk:
            self.record.log(b)
        self.send_gcs(pk)

    @property
    def armed(self) -> bool:
        """Armed (contract with the failsafe work): disarmed = motors at zero."""
        return self.navigator.armed

    def event(self, kind: str, source: str = "plant", detail: str = "", **extra) -> None:
        self.record.event(self.t_us, kind, source, detail, extra)

    def log_command(self, what: str, msg) -> None:
        """An accepted ground-station command: a log line and an event (the tlog has it)."""
        h = msg.get_header()
        src = f"{h.srcSystem}:{h.srcComponent}"
        print(f"plant: t={self.t_us * 1e-6:.3f} s gcs {src}: {what}", file=sys.stderr)
        self.event("command", "gcs", what, sender=src, record=True)

    def set_rotor(self, rotor: int, value: float, via: str, source: str = "gcs") -> None:
        """Rotor effectiveness lambda (a fault, or its end) from a ground station or the
        scenario; recorded as an event when it changes."""
        value = float(value)
        if float(self.plant.effectiveness[rotor - 1]) == value:
            return
        self.plant.set_effectiveness(rotor, value)
        self.event("rotor_fault", source, via, rotor=int(rotor), effectiveness=value, record=True)
        if source == "gcs":
            self.statustext(f"plant: rotor {rotor} effectiveness {value:.3f} ({via})")

    def gps_recent(self) -> bool:
        g = self.last_gps
        return g is not None and self.t_us - g.time_us < 1_000_000

    def home_amsl_m(self) -> float:
        return self.home_frame.to_lla(*self.navigator.home_ned)[2]

    def rotor_speeds(self) -> tuple:
        tt = getattr(self.plant, "trace_tuple", None)
        if tt is not None:
            L = self.plant.trace_layout
            return tuple(tt()[L.rotor : L.nu])
        return tuple(getattr(self.plant.state, "rotor_speed_rad_s", ()))

    def drop(self, why: str) -> None:
        self.dropped[why] = self.dropped.get(why, 0) + 1

    def _security_report(self, text: str) -> None:
        print(f"plant: {text}", file=sys.stderr)
        self.statustext(f"plant: {text}", m2.MAV_SEVERITY_WARNING)

    # ------------------------------------------------------------ one period

    def _landing_tick(self, samples: tuple) -> None:
        """The land detector on this period's samples and the command applied now (whoever
        flies: the companion, or the fallback), with the effectiveness that command assumes."""
        imu, att, gps = samples
        fs = self.failsafe
        self.landing.observe(imu, att, gps, self.u_applied, fs.lam_in_force())
        self.landing.update(PERIOD_S, self.navigator.descending or fs.flying)

    def _sensor_packets(self, t_us: int, packets: list[bytes]) -> tuple:
        imu, att, gps = self.sensors.sample(self.plant, t_us)
        mav = self.mav_c
        if gps is not None:
            self.last_gps = gps
            self.gps_ned = self.home_frame.to_ned(gps.lat_deg, gps.lon_deg, gps.alt_m)
            packets.append(self.pack(wire.gps_to_msg(mav, gps, self.home_lla[2]), mav))
        a = wire.pack_attitude(mav, att, imu.gyro_frd_rad_s)
        packets.append(a)
        imu1 = getattr(self.sensors, "imu1", None)
        if imu1 is not None:  # the second IMU (HIGHRES_IMU id 1) before the primary
            packets.append(wire.pack_imu(mav, imu1, 1))
        b = wire.pack_imu(mav, imu)  # last: id 0, the primary, triggers the step
        packets.append(b)
        if self.tlog is not None:
            self.record.log_many(packets[-3 if imu1 is not None else -2 :])
        return imu, att, gps

    # ------------------------------------------------------------ main loops

    def wait_for_companion(self) -> bool:
        deadline = time.monotonic() + self.args.start_timeout
        while not self.companion_seen and not self.stop:
            if time.monotonic() > deadline:
                return False
            self.telemetry.heartbeat_if_due()
            self.gcs_out.flush()
            self.poll(0.05)
        return self.companion_seen

    def run(self) -> int:
        self.statustext("plant: waiting for companion")
        if not self.wait_for_companion():
            self.exit_reason = "interrupted" if self.stop else "no companion"
            print(f"plant: {self.exit_reason}", file=sys.stderr)
            return 0 if self.stop else 3
        self.statustext(f"plant: start ({'lockstep' if self.lockstep else 'real time'})")
        self.gc = GcPacer()
        self.wall0, self.cpu0 = time.perf_counter(), time.process_time()
        self.failsafe.start(self.wall0)
        try:
            if self.lockstep:
                transport.set_blocking_timeout(self.sock_c, LOCKSTEP_WAIT_S)
            rc = self._run_lockstep() if self.lockstep else self._run_realtime()
        finally:
            self.gc.close()
            self.sock_c.setblocking(False)
        self.statustext(f"plant: end ({self.exit_reason}) t={self.t_us * 1e-6:.3f} s")
        self.gcs_out.flush()
        return rc

    def _row(self, t_s: float, u_bar) -> dict:
        return self.record.row(self.plant, self.sensors, t_s, u_bar)

    def _run_lockstep(self) -> int:
        n_steps = int(round(self.duration_s / PERIOD_S))
        for k in range(n_steps + 1):
            if self.stop:
                self.exit_reason = "interrupted"
                return 0
            t_us = k * wire.PERIOD_US
            t_s = t_us * 1e-6
            self.t_us = t_us
            packets: list[bytes] = []
            self.scenario_driver.tick(t_s, packets)
            samples = self._sensor_packets(t_us, packets)
            self.link.send_sample(t_us, packets, time.perf_counter())
            # While the companion computes: the land detector on these samples (read at the next
            # period's navigator tick), the trace row of this instant (its u_bar filled in
            # below), ground-station telemetry, heartbeat, a GC slice.
            self._landing_tick(samples)
            row = self._row(t_s, self.u_bar) if self.trace is not None else None
            self.telemetry.tick(t_us)
            self.telemetry.heartbeat_if_due()
            if k % GCS_POLL_PERIODS == 0:
                self.router.poll_gcs()
            self.gcs_out.tick(time.perf_counter())
            self.gc.tick()
            self.record.tick(t_us)
            if not self._await_answer(t_us, packets):
                return 0 if self.stop else 4
            u = self.u_applied = self.u_bar if self.engaged_tick else self.zero_u
            if row is not None:
                self.record.set_applied(row, u)
                self.record.append(row)
            if k == n_steps:
                break
            self.plant.step(u, PERIOD_S)  # a tuple of 6 floats: no array needed
            if self._crash_ended(t_s):
                return 0
        self.exit_reason = "completed"
        return 0

    def _crash_ended(self, t_s: float) -> bool:
        """True (exit reason set) CRASH_GRACE_S after a crash."""
        if not self.scenario_driver.crash_ended(t_s):
            return False
        self.exit_reason = "crashed"
        return True

    def _await_answer(self, t_us: int, packets: list[bytes]) -> bool:
        t_sent = time.monotonic()
        t_resend = t_sent + RESEND_AFTER_S
        while self.link.answer_time_us != t_us:
            now = time.monotonic()
            self.failsafe.lockstep_waiting(time.perf_counter(), now - t_sent)
            if self.stop:
                self.exit_reason = "interrupted"
                return False
            if now - t_sent > self.args.link_timeout:
                self.exit_reason = "link timeout"
                print(
                    f"plant: no answer to t={t_us} us for {self.args.link_timeout} s",
                    file=sys.stderr,
                )
                return False
            if now >= t_resend:  # same messages (re-signed if signing): the companion answers
                # duplicates; after a long wait the target in force first (a new companion?)
                self.send_companion(
                    security.fresh(self.mav_c, self.failsafe.resend_prefix() + packets)
                )
                self.link.resends += 1
                t_resend = now + RESEND_AFTER_S
                self.telemetry.heartbeat_if_due()
                self.gcs_out.flush()
                self.record.flush()  # stalled: nothing is left only in memory
            if now - t_sent > GCS_STALL_S:
                self.router.poll_gcs()
            self.router.poll_companion()  # up to LOCKSTEP_WAIT_S
        self.failsafe.lockstep_answered(time.monotonic() - t_sent)
        return True

    def _answer_in_time(self, t_us: int) -> None:
        """Real time: serve the links up to ANSWER_WAIT_S (wall) for the companion's answer to
        the sample just sent, so that it is taken (and its round trip timed) when it lands,
        not after this tick's trace row and telemetry. A silent companion costs a sleep."""
        end = time.perf_counter() + ANSWER_WAIT_S
        while self.link.answer_time_us != t_us and not self.stop:
            left = end - time.perf_counter()
            if left <= 0.0:
                return
            self.poll(left)

    def _run_realtime(self) -> int:
        n_sub = int(round(self.duration_s * 1e6 / SUBSTEP_US))
        t0 = time.perf_counter()
        per_sensor = wire.PERIOD_US // SUBSTEP_US
        transport.set_timer_slack_ns(TIMER_SLACK_NS)
        for j in range(n_sub + 1):
            due = t0 + j * SUBSTEP_US * 1e-6
            spin_s = SENSOR_SPIN_S if j % per_sensor == 0 else 0.0
            while True:  # serve the links until this substep is due
                now = time.perf_counter()
                if now >= due or self.stop:
                    break
                # a sensor tick is the companion's clock: the last SENSOR_SPIN_S are polled
                # without sleeping (a select wake-up comes 50-100 us late, scheduler and slack)
                left = due - now
                self.poll(left - spin_s if left > spin_s else 0.0)
            if self.stop:
                self.exit_reason = "interrupted"
                return 0
            t_us = j * SUBSTEP_US
            self.t_us = t_us
            if j % per_sensor == 0:
                t_s = t_us * 1e-6
                self.tick_late_s.append(time.perf_counter() - due)
                packets: list[bytes] = []
                self.scenario_driver.tick(t_s, packets)
                samples = self._sensor_packets(t_us, packets)
                self._landing_tick(samples)
                self.failsafe.realtime_tick(time.perf_counter(), *samples, packets)
                self.link.send_sample(t_us, packets, time.perf_counter())
                u = self.failsafe.applied(self.u_bar if self.engaged_tick else self.zero_u)
                self._answer_in_time(t_us)  # the answer taken as it lands, the books after it
                self.link.expire()
                if self.trace is not None:
                    self.record.append(self._row(t_s, u))  # the command flown up to t_s
                self.telemetry.tick(t_us)
                self.telemetry.heartbeat_if_due()
            if j == n_sub:
                break
            self.poll(0.0)  # take a command that arrived meanwhile
            self.u_applied = self.failsafe.applied(self.u_bar if self.engaged_tick else self.zero_u)
            self.plant.step(self.u_applied, SUBSTEP_US * 1e-6)
            self.gcs_out.tick(time.perf_counter())
            self.gc.tick()  # before waiting for the next substep
            self.record.tick(t_us)
            if self._crash_ended(t_us * 1e-6):
                return 0
            after = self.navigator.settings.disarm_after_land_s + CRASH_GRACE_S
            if self.failsafe.landed_for_s(t_us * 1e-6) > after and not self.navigator.armed:
                self.exit_reason = "failsafe landed"  # landed, disarmed: nothing more will fly
                break
        self.link.close_books()
        if self.exit_reason == "running":
            self.exit_reason = "completed"
        return 0

    # ------------------------------------------------------------ outputs

    def stats(self) -> dict:
        return plant_stats(self, time.perf_counter() - self.wall0)

    def close(self) -> None:
        """Complete files whatever stopped the run: each step runs even if one before failed
        (trace: the rows held in memory; stats: atomically; tlog: the buffered records)."""
        more = [self.record.close_tlog, self.gcs_out.flush, self.sock_c.close, self.sock_g.close]
        close_outputs("plant", self.trace, self.args.stats, self.stats, more)


def _failsafe_config(scenario, args):
    """The scenario's [failsafe] table (defaults if it has none) with the CLI override."""
    cfg = getattr(scenario, "failsafe", None)
    timeout = getattr(args, "link_loss_timeout", None)
    if timeout is None:
        return cfg
    return FailsafeConfig.from_overrides({"link_loss_timeout_s": timeout}, base=cfg)


def _rotor_count(plant, scenario) -> int:
    """The rotors the plant flies: its own count, else its vehicle's or the scenario's (a
    stand-in plant), else six."""
    for obj in (plant, getattr(plant, "vehicle", None), getattr(scenario, "vehicle", None)):
        n = getattr(obj, "n_rotors", None)
        if isinstance(n, int):
            return n
    return 6


def _hover_u_bar(plant) -> np.ndarray:
    """Command held until the companion's first answer (real time only): hover for the model."""
    v = getattr(plant, "vehicle", None)
    n = _rotor_count(plant, None)
    hover = getattr(v, "u_bar_hover_rotors", getattr(v, "u_bar_hover", None))
    if hover is None:
        return np.zeros(n)
    return np.clip(np.broadcast_to(np.asarray(hover, dtype=float), (n,)), 0.0, 1.0)


def run_cli(args) -> int:
    """0 scenario done (or crashed), 2 bad input (one line), 3 no companion, 4 lockstep link
    timeout, 128 + signal when stopped by SIGINT / SIGTERM."""
    paths = (args.trace, args.stats, args.tlog)
    return transport.run_shell("hexftc plant", args, PlantNode, paths, security.refuse_bad_key)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="hexftc plant", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run_cli(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
