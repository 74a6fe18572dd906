"""`hexftc plant`: the plant + sensors as a MAVLink 2 vehicle (sysid 1, compid 1, HEXAROTOR).

Thin shell around `sitl.plant.Plant` and `sitl.sensors.SensorSuite` (built by the same
`build_plant` as `hexftc sim`). Every 3 ms of simulation time it sends GLOBAL_POSITION_INT (when
the GPS yields a fix), ATTITUDE and HIGHRES_IMU to the companion in one datagram, and applies the
u_bar of the ACTUATOR_OUTPUT_STATUS it gets back.

- lockstep (default): time advances one period only when the ACTUATOR_OUTPUT_STATUS whose
  time_usec equals the last HIGHRES_IMU time_usec has arrived (the sensor datagram is resent if
  the answer is lost), so a run is deterministic and the loop is identical to `hexftc sim`;
- real time: a 1 ms wall-clock loop steps the plant with the latest command (zero-order hold).

Also the vehicle's MAVLink face: ground-station telemetry (ports as PX4/ArduPilot SITL:
udp:127.0.0.1:14550 by default), routing GCS <-> companion by target system/component, the
PARAM protocol for SIM_MOT1_EFF..SIM_MOT6_EFF, MAV_CMD_INJECT_FAILURE (PX4 convention),
scenario faults and commands (commands are sent to the companion as SET_POSITION_TARGET_LOCAL_NED,
faults never: the companion must find them itself), and a .tlog of every message both ways.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import select
import sys
import time

import numpy as np

from hexftc import args as cli_args
from hexftc.link import transport, wire
from hexftc.link.gcpacer import GcPacer
from hexftc.model.geodesy import LocalFrame
from hexftc.outputs import provenance
from sitl.autopilot.failsafe import Failsafe
from sitl.autopilot.services import LOCAL_TYPES, Services
from sitl.autopilot.telemetry import Telemetry
from sitl.build import CRASH_GRACE_S
from sitl.fallback import FailsafeConfig

m2 = wire.mavlink2
PERIOD_S = wire.PERIOD_US * 1e-6
SUBSTEP_US = 1000  # real-time plant step, us
RESEND_AFTER_S = 0.2  # lockstep: resend the sensor datagram if unanswered this long (wall)


def add_arguments(p: argparse.ArgumentParser) -> None:
    cli_args.add_scenario(p)
    cli_args.add_mode(p)
    cli_args.add_port_base(p)
    cli_args.add_gcs(p, transport.DEFAULT_GCS_URL)
    cli_args.add_run_overrides(p)
    p.add_argument("--tlog", default=None, help="write every message both ways here")
    p.add_argument("--trace", default=None, help="write plant trace rows (.npz) here")
    p.add_argument("--stats", default=None, help="write link statistics (.json) here")
    p.add_argument("--start-timeout", type=float, default=60.0, help="wait for companion, s")
    p.add_argument("--link-timeout", type=float, default=20.0, help="lockstep: give up, s")
    cli_args.add_failsafe(p)
    cli_args.add_factory(p)


def _gcs_addresses(urls) -> list[tuple[str, int]]:
    if urls is None:
        urls = [transport.DEFAULT_GCS_URL]
    return [transport.parse_udp_url(u) for u in urls if u.lower() != "none"]


class PlantNode:
    """Plant process state: sockets, plant, routing, statistics. `run()` is the main loop."""

    def __init__(self, args, factory=None) -> None:
        self.f = factory or importlib.import_module(args.factory or "sitl.factory")
        self.scenario = self.f.load_scenario(args.scenario)
        sc = self.scenario
        self.seed = sc.seed if args.seed is None else int(args.seed)
        self.plant, self.sensors = self.f.build_plant(sc, self.seed)
        self.provenance = provenance.plant_part(sc, self.seed)
        warm = getattr(self.f, "warm_up", None)  # kernels loaded before the first period
        self.warm_up_s = warm(sc) if warm is not None else 0.0
        self.lockstep = bool(args.lockstep)
        self.duration_s = float(sc.duration_s if args.duration is None else args.duration)
        if not (math.isfinite(self.duration_s) and self.duration_s >= 0):
            raise ValueError(f"--duration = {self.duration_s!r} must be >= 0")
        self.home_lla = tuple(sc.home_lla)
        self.home_frame = LocalFrame(*self.home_lla)  # ground-station position telemetry
        self.faults = sorted(sc.faults, key=lambda x: x.t_s)
        self.commands = sorted(sc.commands, key=lambda x: x.t_s)
        # One encoder per link, so each receiver sees a gap-free sequence (loss counting).
        self.mav = wire.make_mav(wire.SYSID, wire.COMPID_PLANT)  # ground-station link
        self.mav_c = wire.make_mav(wire.SYSID, wire.COMPID_PLANT)  # companion link
        base = int(args.port_base)
        self.sock_c = transport.udp_socket(base)  # companion link
        self.sock_g = transport.udp_socket(base + 2)  # ground stations
        self.companion_addr = ("127.0.0.1", base + 1)
        self.gcs_peers = _gcs_addresses(args.gcs)
        self.parser_c, self.parser_g = wire.DatagramParser(), wire.DatagramParser()
        self.stats_c, self.stats_g = transport.LinkStats(), transport.LinkStats()
        self.tlog = transport.TlogWriter(args.tlog) if args.tlog else None
        self.trace = self.f.TraceRecorder() if args.trace else None
        self.args = args
        self.stop = False
        self.dropped: dict[str, int] = {}
        self.u_bar = tuple(float(x) for x in _hover_u_bar(self.plant))
        self.answer_time_us = -1  # time_usec of the latest ACTUATOR_OUTPUT_STATUS taken
        self.sent_wall: dict[int, float] = {}  # sensor time_us -> wall send time
        self.rtt_s: list[float] = []
        self.tick_late_s: list[float] = []
        self.resends = 0
        self.unanswered = 0
        self.companion_seen = False
        self.last_gps = None
        self.services = Services(self)
        self.telemetry = Telemetry(self)
        self.events: list[dict] = []  # {t_s, source, kind, detail}: failsafes, rejoins, ...
        vehicle = getattr(self.plant, "vehicle", None)  # None: a stand-in plant, report only
        self.failsafe = Failsafe(self, _failsafe_config(sc, args), vehicle)
        self.t_us = 0
        self.wall0 = time.perf_counter()
        self.gc = None  # GcPacer while the loop runs
        self.exit_reason = "running"

    # ------------------------------------------------------------ sending / logging

    def _log(self, packet: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(time.time_ns() // 1000, packet)

    def pack(self, msg, mav=None) -> bytes:
        buf = wire.pack(mav or self.mav, msg)
        self._log(buf)
        return buf

    def send_companion(self, packets: list[bytes]) -> None:
        try:
            self.sock_c.sendto(b"".join(packets), self.companion_addr)
        except OSError:
            self.drop("send_companion_error")

    def send_gcs(self, packets: list[bytes]) -> None:
        if not packets:
            return
        data = b"".join(packets)
        for addr in self.gcs_peers:
            try:
                self.sock_g.sendto(data, addr)
            except OSError:
                self.drop("send_gcs_error")

    def statustext(self, text: str, severity: int = m2.MAV_SEVERITY_INFO) -> None:
        """To the ground stations only (never to the companion)."""
        msg = self.mav.statustext_encode(severity, text[:50].encode())
        self.send_gcs([self.pack(msg)])

    def drop(self, why: str) -> None:
        self.dropped[why] = self.dropped.get(why, 0) + 1

    # ------------------------------------------------------------ receiving / routing

    def poll(self, timeout_s: float) -> None:
        """Wait up to timeout_s for traffic, then handle every waiting datagram."""
        try:
            r, _, _ = select.select([self.sock_c, self.sock_g], [], [], max(0.0, timeout_s))
        except InterruptedError:
            return
        if self.sock_c in r:
            for data, _addr in transport.recv_all(self.sock_c):
                for msg in self.parser_c.parse(data):
                    self.stats_c.on_message(msg)
                    self._log(msg.get_msgbuf())
                    self.from_companion(msg)
        if self.sock_g in r:
            for data, addr in transport.recv_all(self.sock_g):
                msgs = self.parser_g.parse(data)
                if msgs and addr not in self.gcs_peers:
                    self.gcs_peers.append(addr)  # answer whoever talks to us, as PX4 does
                for msg in msgs:
                    self.stats_g.on_message(msg)
                    self._log(msg.get_msgbuf())
                    self.from_gcs(msg)

    def from_companion(self, msg) -> None:
        h = msg.get_header()
        if h.srcSystem != wire.SYSID or h.srcComponent != wire.COMPID_COMPANION:
            self.drop("companion_link_foreign_source")
            return
        self.companion_seen = True
        now = time.perf_counter()
        self.failsafe.on_message(now)
        t = msg.get_type()
        if t == "ACTUATOR_OUTPUT_STATUS":
            try:
                u = wire.msg_to_u_bar(msg)
            except wire.MavlinkInputError:
                self.drop("bad_actuator_output")
                return
            tu = int(msg.time_usec)
            if tu <= self.answer_time_us:
                self.drop("duplicate_actuator_output")  # answer to a resent sample
                return
            self.answer_time_us = tu
            self.u_bar = u
            self.failsafe.on_command(now)
            sent = self.sent_wall.pop(tu, None)
            if sent is not None:
                self.rtt_s.append(now - sent)
            return
        if t == "NAMED_VALUE_FLOAT":
            self.failsafe.note_named_value(msg)  # LAM1..6: the fallback's mixer, if it flies
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts == wire.SYSID and getattr(msg, "target_component", 0) in (0, 1):
            self.services.handle(msg)
            return
        self.send_gcs([bytes(msg.get_msgbuf())])  # companion telemetry -> ground stations

    def from_gcs(self, msg) -> None:
        t = msg.get_type()
        if t == "ACTUATOR_OUTPUT_STATUS":
            self.drop("gcs_actuator_output")  # motors obey the companion only
            return
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        if ts is None:  # broadcast message type (HEARTBEAT, ...): pass on
            self.send_companion([bytes(msg.get_msgbuf())])
            return
        if ts not in (0, wire.SYSID):
            self.drop("unknown_target_system")
            return
        if tc == wire.COMPID_COMPANION or (
            t == "SET_POSITION_TARGET_LOCAL_NED" and tc in (0, wire.COMPID_PLANT)
        ):  # the companion is this vehicle's position controller
            if t == "SET_POSITION_TARGET_LOCAL_NED":
                self._note_target(msg)
            self.send_companion([bytes(msg.get_msgbuf())])
        elif tc == wire.COMPID_PLANT:
            self.services.handle(msg)
        elif tc == 0:
            if t in LOCAL_TYPES:
                self.services.handle(msg)
            else:
                self.send_companion([bytes(msg.get_msgbuf())])
        else:
            self.drop("unknown_target_component")

    def _note_target(self, msg) -> None:
        """A ground station's position target on its way to the companion: now in force."""
        try:
            self.failsafe.note_target(*wire.msg_to_position_target(msg))
        except wire.MavlinkInputError:
            pass  # the companion refuses it too

    # ------------------------------------------------------------ PARAM / COMMAND

    # ------------------------------------------------------------ telemetry

    # ------------------------------------------------------------ scenario

    def _scenario_events(self, t_s: float, state: list[int], packets: list[bytes]) -> None:
        fi, ci = state
        while fi < len(self.faults) and self.faults[fi].t_s <= t_s + 1e-9:
            f = self.faults[fi]
            self.plant.set_effectiveness(f.rotor, f.effectiveness)
            self.statustext(f"plant: scenario fault rotor {f.rotor} eff {f.effectiveness:.2f}")
            fi += 1
        while ci < len(self.commands) and self.commands[ci].t_s <= t_s + 1e-9:
            c = self.commands[ci]
            msg = wire.position_target_to_msg(
                self.mav_c,
                round(t_s * 1000),
                tuple(c.position_ned_m),
                math.radians(c.yaw_rate_deg_s),
                wire.COMPID_COMPANION,
            )
            packets.append(self.pack(msg, self.mav_c))
            self.failsafe.note_target(c.position_ned_m, math.radians(c.yaw_rate_deg_s))
            ci += 1
        state[0], state[1] = fi, ci

    def _sensor_packets(self, t_us: int, packets: list[bytes]) -> tuple:
        imu, att, gps = self.sensors.sample(self.plant, t_us)
        mav = self.mav_c
        if gps is not None:
            self.last_gps = gps
            packets.append(self.pack(wire.gps_to_msg(mav, gps, self.home_lla[2]), mav))
        a = wire.pack_attitude(mav, att, imu.gyro_frd_rad_s)
        b = wire.pack_imu(mav, imu)  # last: triggers the step
        if self.tlog is not None:
            self._log(a)
            self._log(b)
        packets += (a, b)
        return imu, att, gps

    # ------------------------------------------------------------ main loops

    def wait_for_companion(self) -> bool:
        deadline = time.monotonic() + self.args.start_timeout
        while not self.companion_seen and not self.stop:
            if time.monotonic() > deadline:
                return False
            self.telemetry.heartbeat_if_due()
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
        self.wall0 = time.perf_counter()
        self.failsafe.start(self.wall0)
        try:
            rc = self._run_lockstep() if self.lockstep else self._run_realtime()
        finally:
            self.gc.close()
        self.statustext(f"plant: end ({self.exit_reason}) t={self.t_us * 1e-6:.3f} s")
        return rc

    def _row(self, t_s: float, u_bar) -> dict:
        sensors = self.sensors if hasattr(self.sensors, "gps_error_ned_m") else None
        return self.f.plant_row(self.plant, t_s, u_bar, sensors)

    def _record(self, t_s: float, u_bar) -> None:
        self.trace.append(self._row(t_s, u_bar))

    def _run_lockstep(self) -> int:
        n_steps = int(round(self.duration_s / PERIOD_S))
        ev = [0, 0]
        crash_t = None
        for k in range(n_steps + 1):
            if self.stop:
                self.exit_reason = "interrupted"
                return 0
            t_us = k * wire.PERIOD_US
            t_s = t_us * 1e-6
            self.t_us = t_us
            packets: list[bytes] = []
            self._scenario_events(t_s, ev, packets)
            self._sensor_packets(t_us, packets)
            self.sent_wall[t_us] = time.perf_counter()
            self.send_companion(packets)
            # While the companion computes: the trace row of this instant (its u_bar filled in
            # below), ground-station telemetry, heartbeat, a GC slice.
            row = self._row(t_s, self.u_bar) if self.trace is not None else None
            self.telemetry.tick(t_us)
            self.telemetry.heartbeat_if_due()
            self.gc.tick()
            if not self._await_answer(t_us, packets):
                return 0 if self.stop else 4
            u = self.u_bar
            if row is not None:
                row["u_bar_applied"] = tuple(u)
                self.trace.append(row)
            if k == n_steps:
                break
            self.plant.step(u, PERIOD_S)  # a tuple of 6 floats: no array needed
            if self.plant.crashed and crash_t is None:
                crash_t = t_s
                self.statustext("plant: crashed", m2.MAV_SEVERITY_CRITICAL)
            if crash_t is not None and t_s - crash_t > CRASH_GRACE_S:
                self.exit_reason = "crashed"
                return 0
        self.exit_reason = "completed"
        return 0

    def _await_answer(self, t_us: int, packets: list[bytes]) -> bool:
        t_sent = time.monotonic()
        t_resend = t_sent + RESEND_AFTER_S
        while self.answer_time_us != t_us:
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
            if now >= t_resend:  # same bytes: the companion answers duplicates (after a long
                # wait with the target in force first, for a companion that may be new)
                self.send_companion(self.failsafe.resend_prefix() + packets)
                self.resends += 1
                t_resend = now + RESEND_AFTER_S
                self.telemetry.heartbeat_if_due()
            self.poll(min(0.05, max(0.0, t_resend - now)))
        self.failsafe.lockstep_answered(time.monotonic() - t_sent)
        return True

    def _run_realtime(self) -> int:
        n_sub = int(round(self.duration_s * 1e6 / SUBSTEP_US))
        ev = [0, 0]
        crash_t = None
        t0 = time.perf_counter()
        per_sensor = wire.PERIOD_US // SUBSTEP_US
        for j in range(n_sub + 1):
            due = t0 + j * SUBSTEP_US * 1e-6
            while True:  # serve the links until this substep is due
                now = time.perf_counter()
                if now >= due or self.stop:
                    break
                self.poll(due - now)
            if self.stop:
                self.exit_reason = "interrupted"
                return 0
            t_us = j * SUBSTEP_US
            self.t_us = t_us
            if j % per_sensor == 0:
                t_s = t_us * 1e-6
                self.tick_late_s.append(time.perf_counter() - due)
                packets: list[bytes] = []
                self._scenario_events(t_s, ev, packets)
                samples = self._sensor_packets(t_us, packets)
                self.failsafe.realtime_tick(time.perf_counter(), *samples, packets)
                self.sent_wall[t_us] = time.perf_counter()
                self.send_companion(packets)
                if len(self.sent_wall) > 300:  # unanswered for ~1 s: count as lost
                    for key in sorted(self.sent_wall)[:-300]:
                        del self.sent_wall[key]
                        self.unanswered += 1
                if self.trace is not None:
                    self._record(t_s, self.failsafe.applied(self.u_bar))
                self.telemetry.tick(t_us)
                self.telemetry.heartbeat_if_due()
            if j == n_sub:
                break
            self.poll(0.0)  # take a command that arrived meanwhile
            self.plant.step(self.failsafe.applied(self.u_bar), SUBSTEP_US * 1e-6)
            self.gc.tick()  # before waiting for the next substep
            if self.plant.crashed and crash_t is None:
                crash_t = t_us * 1e-6
                self.statustext("plant: crashed", m2.MAV_SEVERITY_CRITICAL)
            if crash_t is not None and t_us * 1e-6 - crash_t > CRASH_GRACE_S:
                self.exit_reason = "crashed"
                return 0
            if self.failsafe.landed_for_s(t_us * 1e-6) > CRASH_GRACE_S:
                self.exit_reason = "failsafe landed"  # motors cut: nothing more will fly
                break
        self.unanswered += len(self.sent_wall)
        if self.exit_reason == "running":
            self.exit_reason = "completed"
        return 0

    # ------------------------------------------------------------ outputs

    def stats(self) -> dict:
        wall = time.perf_counter() - self.wall0
        rtt = np.asarray(self.rtt_s) * 1e3
        late = np.asarray(self.tick_late_s) * 1e3
        d = {
            "mode": "lockstep" if self.lockstep else "realtime",
            "warm_up_s": self.warm_up_s,
            "exit_reason": self.exit_reason,
            "sim_time_s": self.t_us * 1e-6,
            "wall_time_s": wall,
            "realtime_factor": self.t_us * 1e-6 / wall if wall > 0 else None,
            "from_companion": self.stats_c.as_dict(),
            "from_gcs": self.stats_g.as_dict(),
            "bad_packets": self.parser_c.bad + self.parser_g.bad,
            "dropped": dict(self.dropped),
            "lockstep_resends": self.resends,
            "unanswered_samples": self.unanswered,
            "tlog_records": self.tlog.records if self.tlog is not None else 0,
            "gcs_peers": [f"{h}:{p}" for h, p in self.gcs_peers],
            "crashed": bool(self.plant.crashed),
            "gc_collections": list(self.gc.collections) if self.gc is not None else None,
            "round_trip_ms": transport.stats_ms(rtt),
            "failsafe": self.failsafe.stats(),
            "events": list(self.events),
            "provenance": self.provenance,  # launch moves it into summary.json's provenance
        }
        if not self.lockstep:
            d["sensor_tick_lateness_ms"] = transport.stats_ms(late)
            d["sensor_ticks_late_over_1ms"] = int(np.sum(late > 1.0))
        return d

    def close(self) -> None:
        args = self.args
        if self.trace is not None and args.trace:
            np.savez(args.trace, **self.trace.arrays())
        if args.stats:
            with open(args.stats, "w") as fh:
                json.dump(self.stats(), fh, indent=2)
        if self.tlog is not None:
            self.tlog.close()
        self.sock_c.close()
        self.sock_g.close()


def _failsafe_config(scenario, args):
    """The scenario's [failsafe] table (defaults if it has none) with the CLI override."""
    cfg = getattr(scenario, "failsafe", None)
    timeout = getattr(args, "link_loss_timeout", None)
    if timeout is None:
        return cfg
    return FailsafeConfig.from_overrides({"link_loss_timeout_s": timeout}, base=cfg)


def _hover_u_bar(plant) -> np.ndarray:
    """Command held until the companion's first answer (real time only): hover for the model."""
    v = getattr(plant, "vehicle", None)
    hover = getattr(v, "u_bar_hover", None)
    if hover is None:
        return np.zeros(wire.N_MOTORS)
    return np.clip(np.broadcast_to(np.asarray(hover, dtype=float), (wire.N_MOTORS,)), 0.0, 1.0)


def run_cli(args) -> int:
    """0 scenario done (or crashed), 2 bad input (one line), 3 no companion, 4 lockstep link
    timeout, 128 + signal when stopped by SIGINT / SIGTERM."""

    def make():
        transport.check_writable(args.trace, args.stats, args.tlog)
        return PlantNode(args)

    return transport.run_program("hexftc plant", make)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="hexftc plant", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run_cli(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
