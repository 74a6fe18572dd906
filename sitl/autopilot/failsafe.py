"""Supervision of the companion link by the plant, and the failsafe it owns (docs/failsafes.md).

Real time (the settings are the scenario's `[failsafe]` table, `sitl.fallback.FailsafeConfig`):
- link loss: no valid, in-order ACTUATOR_OUTPUT_STATUS for more than `link_loss_timeout_s`
  (wall clock; the socket is read once more before deciding) -> STATUSTEXT CRITICAL, HEARTBEAT
  system_status MAV_STATE_CRITICAL, and with `action = "land"` the plant's own
  `sitl.fallback.FallbackController` flies: level, descend at `land_speed_m_s`, motors cut
  (u_bar = 0) once the vehicle's land detector (`sitl.autopilot.landing`, the one every landing
  uses) says landed; the navigator then disarms after COM_DISARM_LAND; a landed vehicle stays
  cut (re-arming is a ground station's business);
- recovery: commands in order, no gap over `recovery_gap_s`, for `recovery_s` -> the companion's
  commands drive the motors again (STATUSTEXT NOTICE);
- rejoin: the first companion message after a link loss (a restarted companion's HEARTBEAT)
  gets the position target in force resent at once; it is also resent every `target_resend_s`.
Lockstep: nothing flies without an answer, so no fallback: a STATUSTEXT every
`lockstep_report_s` while the plant waits, then `--link-timeout`; the target in force is resent
with the first message after any wait over `link_loss_timeout_s` (idempotent for the
controller; reported as a rejoin only after a reported wait).

State for the other parts (PHASE3 contract): `active`, `reason`; events go into `node.events`
({t_s, source "plant", kind, detail}; kinds starting "failsafe_" are activations/recoveries).
"""

from __future__ import annotations

import math
import time

from hexftc.link import wire
from hexftc.scenario.config import FailsafeConfig
from sitl.autopilot.landing import LandDetectorSettings
from sitl.fallback import FallbackController

m2 = wire.mavlink2
PERIOD_S = wire.PERIOD_US * 1e-6
MAX_EVENTS = 1000  # events this supervisor records (a flapping link must not grow memory)


class Failsafe:
    """The link supervisor of a `PlantNode` (its clock, encoders, statustext and events)."""

    def __init__(self, node, config: FailsafeConfig | None, vehicle=None) -> None:
        self.node = node
        self.cfg = cfg = config or FailsafeConfig()
        land = cfg.action == "land" and vehicle is not None
        self.fallback = FallbackController(vehicle, cfg) if land else None
        self.active = False
        self.reason: str | None = None
        self.motors_cut = False  # the fallback landed: u_bar = 0 whatever the companion sends
        self._disarmed_since_cut = False  # ... and the navigator has disarmed since
        self._cut_t_s: float | None = None
        self._engaged_t_s = 0.0
        self.silent = False  # not heard for a while: the next message gets the target resent
        self._announce = False  # ... and is reported as a rejoin (after a loss / wait report)
        self.last_cmd_wall: float | None = None
        self.last_rx_wall = -math.inf  # any companion message
        self.lost_wall = 0.0
        self._stream_t0: float | None = None
        self._stream_last = 0.0
        self._u = None  # the fallback's command in force
        self.target: tuple | None = None  # (position_ned_m, yaw_rate_rad_s) in force
        self.n_rotors = n = int(getattr(node, "n_rotors", 6))
        self.lam_reported = [1.0] * n  # the companion's last LAM1..LAMN
        self._lam_names = {f"LAM{i + 1}": i for i in range(n)}
        self._next_resend = math.inf
        self._wait_reports = 0
        self.activations = 0
        self.recoveries = 0
        self.rejoins = 0
        self.target_resends = 0
        self.detection_s: list[float] = []  # command silence when the loss was declared, s
        self.n_events = 0
        self.events_dropped = 0

    # ------------------------------------------------------------ helpers

    @property
    def flying(self) -> bool:
        """The fallback flies the vehicle now (it always descends)."""
        return self.active and self.fallback is not None and not self.motors_cut

    def lam_in_force(self):
        """The rotor effectiveness the command in force assumes: the fallback's while it flies,
        else the companion's last reported lam_hat."""
        return self.fallback.lam if self.flying else self.lam_reported

    def land_detector_settings(self) -> LandDetectorSettings:
        """The land detector's trigger time and vertical-speed bound from `[failsafe]`."""
        return LandDetectorSettings(
            trigger_s=float(self.cfg.land_detect_s),
            vz_max_m_s=float(self.cfg.land_detect_speed_m_s),
        )

    def _event(self, kind: str, detail: str, **extra) -> None:
        if self.n_events >= MAX_EVENTS:
            self.events_dropped += 1
            return
        self.n_events += 1
        t_s = self.node.t_us * 1e-6
        self.node.events.append(
            {"t_s": t_s, "source": "plant", "kind": kind, "detail": detail, **extra}
        )

    def note_named_value(self, msg) -> None:
        """The companion's NAMED_VALUE_FLOAT telemetry: LAM1..LAMN (its lam_hat, N the
        vehicle's rotors; other names ignored) is what the fallback's mixer assumes when it takes
        over."""
        name = msg.name
        name = (name.decode(errors="replace") if isinstance(name, bytes) else name).rstrip("\0")
        i = self._lam_names.get(name)
        if i is not None:
            v = float(msg.value)
            if math.isfinite(v) and 0.0 <= v <= 1.0:
                self.lam_reported[i] = v

    def note_target(self, position_ned_m, yaw_rate_rad_s: float) -> None:
        """A position target was sent to the companion: it is the one in force."""
        self.target = (tuple(float(x) for x in position_ned_m), float(yaw_rate_rad_s))

    def target_packet(self) -> list[bytes]:
        """The target in force, encoded for the companion link (empty if none yet)."""
        if self.target is None:
            return []
        node = self.node
        msg = wire.position_target_to_msg(
            node.mav_c, node.t_us // 1000, self.target[0], self.target[1], wire.COMPID_COMPANION
        )
        self.target_resends += 1
        return [node.pack(msg, node.mav_c)]

    # ------------------------------------------------------------ both modes

    def start(self, now: float) -> None:
        """The loop starts: the command clock starts now."""
        self.last_cmd_wall = now
        self._next_resend = now + self.cfg.target_resend_s

    def on_message(self, now: float) -> None:
        """Any message from the companion (checked source)."""
        self.last_rx_wall = now
        if self.silent:
            self.silent = False
            if self._announce:  # a declared loss / a reported wait: say so
                self._announce = False
                self.rejoins += 1
                gap = now - self.last_cmd_wall  # since its last command
                self._event("companion_rejoined", f"heard again after {gap:.2f} s", silence_s=gap)
                self.node.statustext(
                    f"plant: companion heard again after {gap:.1f} s", m2.MAV_SEVERITY_NOTICE
                )
            self.node.send_companion(self.target_packet())

    def on_command(self, now: float) -> None:
        """A valid, in-order command was taken (time_usec newer than the last)."""
        self.last_cmd_wall = now
        if not self.active:
            return
        if self._stream_t0 is None or now - self._stream_last > self.cfg.recovery_gap_s:
            self._stream_t0 = now  # a new stream starts
        self._stream_last = now
        if not self.motors_cut and now - self._stream_t0 >= self.cfg.recovery_s:
            self._recover(now)

    def _recover(self, now: float) -> None:
        lost_for = now - self.lost_wall
        self.active = False
        self.reason = None
        self._stream_t0 = None
        self._u = None
        if self.fallback is not None:
            self.fallback.release()
        self.recoveries += 1
        self._event(
            "failsafe_recovered",
            f"companion in control again after {lost_for:.2f} s",
            lost_for_s=lost_for,
        )
        self.node.statustext(
            f"plant: companion in control again ({lost_for:.1f} s)", m2.MAV_SEVERITY_NOTICE
        )

    def _declare_loss(self, now: float, silence_s: float) -> None:
        self.active = True
        self.silent = self._announce = True
        self.lost_wall = now
        self._stream_t0 = None
        self.activations += 1
        if len(self.detection_s) < MAX_EVENTS:
            self.detection_s.append(silence_s)
        self.reason = "companion link lost"
        what = "fallback lands" if self.fallback is not None else "holding last command"
        short = "landing" if self.fallback is not None else "holding"
        self._event(
            "failsafe_link_loss",
            f"no companion command for {silence_s:.3f} s: {what}",
            silence_s=silence_s,
            lam_assumed=list(self.lam_reported),
        )
        self.node.statustext(
            f"plant: companion lost ({silence_s:.2f} s): {short}", m2.MAV_SEVERITY_CRITICAL
        )
        if self.fallback is not None:
            self.fallback.set_effectiveness(self.lam_reported)  # the companion's last lam_hat
            nav = getattr(self.node, "navigator", None)
            if nav is not None:  # the one land speed in force (MPC_LAND_SPEED may have changed)
                self.fallback.land_speed_m_s = nav.settings.land_speed_m_s
            self.fallback.engage()
            self._engaged_t_s = self.node.t_us * 1e-6
        self.node.telemetry.next_hb_wall = 0.0  # HEARTBEAT CRITICAL now, not within 1 s

    # ------------------------------------------------------------ real time

    def realtime_tick(self, now: float, imu, att, gps, packets: list[bytes]) -> None:
        """At each sensor sample (real time): supervise, run the fallback, resend the target."""
        fb = self.fallback
        if fb is not None:
            fb.observe(imu, att, gps)
        nav = getattr(self.node, "navigator", None)
        if self.motors_cut and nav is not None:
            if not nav.armed:
                self._disarmed_since_cut = True
            elif self._disarmed_since_cut:
                self._rearmed()  # a ground station armed again after the fallback landing
        # not engaged (disarmed, or landed before a takeoff): motors at zero, nothing to save
        engaged = getattr(self.node, "engaged_tick", True)
        if engaged and not self.active and now - self.last_cmd_wall > self.cfg.link_loss_timeout_s:
            self.node.poll(0.0)  # late ourselves? read what is waiting before deciding
            silence = time.perf_counter() - self.last_cmd_wall
            if silence > self.cfg.link_loss_timeout_s:
                self._declare_loss(now, silence)
        if self.flying:
            if nav is not None and nav.landed:  # the land detector (node._landing_tick)
                self._landed()
            else:
                self._u = fb.command(imu, att, PERIOD_S)
        if now >= self._next_resend:
            self._next_resend = now + self.cfg.target_resend_s
            packets += self.target_packet()

    def landed_for_s(self, t_s: float) -> float:
        """Simulation time since the fallback cut the motors (-1 if it has not)."""
        return -1.0 if self._cut_t_s is None else t_s - self._cut_t_s

    def _landed(self) -> None:
        self.motors_cut = True
        self._cut_t_s = self.node.t_us * 1e-6
        self.reason = "companion link lost: landed, motors cut"
        events = getattr(self.node.plant, "events", ())  # the plant's truth, for the record
        t0 = self._engaged_t_s
        touch = [e for e in events if e.get("kind") == "touchdown" and e["t_s"] >= t0]
        speeds = [e["impact_speed_m_s"] for e in touch if e.get("impact_speed_m_s") is not None]
        self._event(
            "failsafe_landed",
            "fallback landed, motors cut",
            touchdown_t_s=touch[0]["t_s"] if touch else None,
            touchdown_speed_m_s=max(speeds) if speeds else None,
        )
        self.node.statustext("plant: fallback landed, motors cut", m2.MAV_SEVERITY_CRITICAL)
        # the navigator (landed) disarms after COM_DISARM_LAND, as after any landing

    def _rearmed(self) -> None:
        """Armed again after a fallback landing: the failsafe starts afresh (it triggers again
        after link_loss_timeout_s if the companion is still silent)."""
        self.motors_cut = self._disarmed_since_cut = False
        self._cut_t_s = None
        self.active = False
        self.reason = None
        self._u = None
        self.last_cmd_wall = time.perf_counter()
        if self.fallback is not None:
            self.fallback.release()
        self._event("failsafe_cleared", "armed again after the fallback landing")

    def applied(self, u_bar):
        """What the motors get: the companion's u_bar unless the failsafe flies; zeros when
        not engaged (`node.engaged_tick`: disarmed, or on the ground before a takeoff) or after
        the fallback landed."""
        if self.motors_cut or not getattr(self.node, "engaged_tick", True):
            return (0.0,) * self.n_rotors
        if self.active and self._u is not None:
            return self._u
        return u_bar

    # ------------------------------------------------------------ lockstep

    def lockstep_waiting(self, now: float, waited_s: float) -> None:
        """The plant has waited waited_s (wall) for the answer to the current sample."""
        cfg = self.cfg
        quiet_s = now - max(now - waited_s, self.last_rx_wall)  # nothing heard for this long
        if quiet_s > cfg.link_loss_timeout_s and not self.silent:
            self.silent = True  # the next message is a rejoin (a restarted companion?)
            self.lost_wall = now - quiet_s
        if waited_s >= (self._wait_reports + 1) * cfg.lockstep_report_s:
            self._wait_reports += 1
            self._announce = self.silent  # heard meanwhile (a new companion): no second rejoin
            left = max(0.0, self.node.args.link_timeout - waited_s)
            if self._wait_reports == 1:
                self._event("lockstep_wait", "waiting for the companion's answer")
            self.node.statustext(
                f"plant: no answer for {waited_s:.0f} s, link timeout in {left:.0f} s",
                m2.MAV_SEVERITY_WARNING,
            )

    def resend_prefix(self) -> list[bytes]:
        """Lockstep: what goes before a resent sensor datagram: the target in force once the
        wait is over `link_loss_timeout_s` (a restarted companion gets it before its first
        step), else nothing."""
        return self.target_packet() if self.silent else []

    def lockstep_answered(self, waited_s: float) -> None:
        if self._wait_reports:
            self._event("lockstep_resumed", f"answer after {waited_s:.2f} s", waited_s=waited_s)
            self.node.statustext(f"plant: companion answered after {waited_s:.1f} s")
        self._wait_reports = 0

    # ------------------------------------------------------------ outputs

    def stats(self) -> dict:
        return {
            "config": {k: getattr(self.cfg, k) for k in self.cfg.__dataclass_fields__},
            "active": self.active,
            "reason": self.reason,
            "motors_cut": self.motors_cut,
            "activations": self.activations,
            "recoveries": self.recoveries,
            "rejoins": self.rejoins,
            "target_resends": self.target_resends,
            "detection_s": list(self.detection_s),
            "events_dropped": self.events_dropped,
        }
