"""HEARTBEAT (1 Hz wall clock, to the ground stations and the companion) and the ground-station
telemetry streams of the true state, decimated in simulation time."""

from __future__ import annotations

import math
import time

from hexftc.link import wire
from hexftc.model.rotation import quat_to_euler

m2 = wire.mavlink2
# Ground-station telemetry periods, simulation time, us.
GCS_PERIOD_US = {"fast": 40_000, "slow": 100_000, "status": 1_000_000}


def _system_status(node) -> int:
    """EMERGENCY after a crash, CRITICAL while a failsafe is active, else ACTIVE."""
    if node.plant.crashed:
        return m2.MAV_STATE_EMERGENCY
    fs = getattr(node, "failsafe", None)
    if fs is not None and fs.active:
        return m2.MAV_STATE_CRITICAL
    return m2.MAV_STATE_ACTIVE


class Telemetry:
    """Telemetry of a `PlantNode` (its plant, encoders, senders and link statistics)."""

    def __init__(self, node) -> None:
        self.node = node
        self.next_us = dict.fromkeys(GCS_PERIOD_US, 0)
        self.next_hb_wall = 0.0
        self.next_flush_wall = 0.0

    def heartbeat_if_due(self) -> None:
        node = self.node
        now = time.monotonic()
        if now < self.next_hb_wall:
            return
        self.next_hb_wall = now + 1.0
        hb = node.mav.heartbeat_encode(
            m2.MAV_TYPE_HEXAROTOR,
            m2.MAV_AUTOPILOT_GENERIC,
            m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m2.MAV_MODE_FLAG_SAFETY_ARMED,
            0,
            _system_status(node),
        )
        node.send_gcs([node.pack(hb)])
        node.send_companion([node.pack(hb, node.mav_c)])
        if node.tlog is not None and now >= self.next_flush_wall:
            node.tlog.flush()
            self.next_flush_wall = now + 0.5

    def tick(self, t_us: int) -> None:
        """Send the streams due at simulation time t_us."""
        node, nxt = self.node, self.next_us
        if t_us < nxt["fast"] and t_us < nxt["slow"] and t_us < nxt["status"]:
            return
        if not node.gcs_peers:
            return
        out = []
        if t_us >= nxt["fast"]:
            nxt["fast"] = t_us + GCS_PERIOD_US["fast"]
            out += self._fast(t_us)
        if t_us >= nxt["slow"]:
            nxt["slow"] = t_us + GCS_PERIOD_US["slow"]
            out += self._slow(t_us)
        if t_us >= nxt["status"]:
            nxt["status"] = t_us + GCS_PERIOD_US["status"]
            out += self._status()
        node.send_gcs([node.pack(m) for m in out])

    def _fast(self, t_us: int) -> list:
        """ATTITUDE, LOCAL_POSITION_NED."""
        s, mav, ms = self.node.plant.state, self.node.mav, t_us // 1000
        r, pi, y = quat_to_euler(tuple(s.quaternion_wxyz))
        w = tuple(s.omega_body_rad_s)
        return [
            mav.attitude_encode(ms, r, pi, y, w[0], w[1], w[2]),
            mav.local_position_ned_encode(ms, *tuple(s.position_ned_m), *tuple(s.velocity_ned_m_s)),
        ]

    def _slow(self, t_us: int) -> list:
        """GLOBAL_POSITION_INT, VFR_HUD, ACTUATOR_OUTPUT_STATUS, GPS_RAW_INT."""
        node = self.node
        s, mav, ms = node.plant.state, node.mav, t_us // 1000
        p, v = tuple(s.position_ned_m), tuple(s.velocity_ned_m_s)
        lat, lon, alt = node.home_frame.to_lla(*p)  # as the GPS model's geodesy
        hdg = round(math.degrees(quat_to_euler(tuple(s.quaternion_wxyz))[2]) % 360.0 * 100)
        vi = [max(-32768, min(32767, round(x * 100))) for x in v]
        out = [
            mav.global_position_int_encode(
                ms,
                round(lat * 1e7),
                round(lon * 1e7),
                round(alt * 1000),
                round(-p[2] * 1000),
                vi[0],
                vi[1],
                vi[2],
                hdg % 36000,
            )
        ]
        gs = math.hypot(v[0], v[1])
        thr = round(100 * sum(node.u_bar) / wire.N_MOTORS)
        out.append(mav.vfr_hud_encode(gs, gs, (hdg // 100) % 360, thr, -p[2], -v[2]))
        out.append(
            mav.actuator_output_status_encode(t_us, wire.ACTIVE_MASK, list(node.u_bar) + [0.0] * 26)
        )
        g = node.last_gps
        if g is not None:
            out.append(
                mav.gps_raw_int_encode(
                    g.time_us,
                    m2.GPS_FIX_TYPE_3D_FIX,
                    round(g.lat_deg * 1e7),
                    round(g.lon_deg * 1e7),
                    round(g.alt_m * 1000),
                    100,
                    150,
                    round(math.hypot(g.vel_ned_m_s[0], g.vel_ned_m_s[1]) * 100),
                    65535,
                    12,
                )
            )
        return out

    def _status(self) -> list:
        """SYS_STATUS (companion-link drop rate)."""
        node = self.node
        rx = node.stats_c.received
        drop = min(10000, round(10000 * node.stats_c.lost / rx)) if rx else 0
        return [node.mav.sys_status_encode(0, 0, 0, 0, 65535, -1, -1, drop, 0, 0, 0, 0, 0)]
