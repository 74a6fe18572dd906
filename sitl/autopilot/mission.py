"""The MAVLink mission protocol (https://mavlink.io/en/services/mission.html), vehicle side:
upload, download, clear and set current, for mission_type MISSION (flown by the navigator)
and FENCE / RALLY (answered, always empty: this vehicle enforces neither).

Functional core: `handle(msg, now_s)` and `poll(now_s)` (wall-clock seconds, the protocol's
timeouts are wall time) return the pymavlink messages to send (encoded with the `mav` given);
no sockets. Upload: MISSION_COUNT -> MISSION_REQUEST_INT 0..n-1 (re-sent after `timeout_s`, at
most `retries` times, then MISSION_ACK OPERATION_CANCELLED) -> MISSION_ACK ACCEPTED, or the
first error (MAV_MISSION_UNSUPPORTED for an unknown command, UNSUPPORTED_FRAME,
INVALID_PARAMn / INVALID_SEQUENCE, NO_SPACE beyond MAX_ITEMS, DENIED while another station
uploads). MISSION_ITEM (float) is taken as well and MISSION_REQUEST answered with MISSION_ITEM
(older clients); both are stored as MISSION_ITEM_INT.
"""

from __future__ import annotations

import math

from hexftc.link import wire
from sitl.autopilot.navigator import SUPPORTED_ITEMS, MissionItem

m2 = wire.mavlink2
MAX_ITEMS = 500
TIMEOUT_S = 1.5  # MAVLink's default item timeout (ms 1500); re-request after it
RETRIES = 5
MISSION, FENCE, RALLY = (
    m2.MAV_MISSION_TYPE_MISSION,
    m2.MAV_MISSION_TYPE_FENCE,
    m2.MAV_MISSION_TYPE_RALLY,
)
GLOBAL_FRAMES = {
    m2.MAV_FRAME_GLOBAL,
    m2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    m2.MAV_FRAME_GLOBAL_INT,
    m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}
NO_POSITION = {m2.MAV_CMD_NAV_RETURN_TO_LAUNCH, m2.MAV_CMD_NAV_DELAY, m2.MAV_CMD_DO_CHANGE_SPEED}
MESSAGES = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",
        "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT",
    }
)


def check_item(it: MissionItem, home_frame=None) -> int:
    """MAV_MISSION_ACCEPTED or the MAV_MISSION_RESULT error of one item."""
    if it.command not in SUPPORTED_ITEMS:
        return m2.MAV_MISSION_UNSUPPORTED
    if it.command in NO_POSITION:
        if it.frame not in GLOBAL_FRAMES | {m2.MAV_FRAME_MISSION}:
            return m2.MAV_MISSION_UNSUPPORTED_FRAME
    elif it.frame not in GLOBAL_FRAMES:
        return m2.MAV_MISSION_UNSUPPORTED_FRAME
    if it.command in (m2.MAV_CMD_NAV_WAYPOINT, m2.MAV_CMD_NAV_LOITER_TIME, m2.MAV_CMD_NAV_DELAY):
        if math.isfinite(it.param1) and not 0.0 <= it.param1 <= 86400.0:
            return m2.MAV_MISSION_INVALID_PARAM1
    if it.command in NO_POSITION:
        return m2.MAV_MISSION_ACCEPTED
    if not -900_000_000 <= it.x <= 900_000_000:
        return m2.MAV_MISSION_INVALID_PARAM5_X
    if not -1_800_000_000 <= it.y <= 1_800_000_000:
        return m2.MAV_MISSION_INVALID_PARAM6_Y
    z_ok = math.isfinite(it.z) and abs(it.z) <= wire.MAX_TARGET_DISTANCE_M
    if not z_ok and not (it.command == m2.MAV_CMD_NAV_LAND and math.isnan(it.z)):
        return m2.MAV_MISSION_INVALID_PARAM7
    if home_frame is not None and (it.x or it.y):
        n, e, _ = home_frame.to_ned(it.x / 1e7, it.y / 1e7, 0.0)  # n, e: altitude immaterial
        if max(abs(n), abs(e)) > wire.MAX_TARGET_DISTANCE_M:
            return m2.MAV_MISSION_INVALID_PARAM5_X
    return m2.MAV_MISSION_ACCEPTED


def item_from_msg(msg) -> MissionItem:
    """MISSION_ITEM_INT or MISSION_ITEM (float degrees, converted) as a MissionItem."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        ok = math.isfinite(x) and math.isfinite(y)
        x, y = (round(x * 1e7), round(y * 1e7)) if ok else (2**31, 2**31)  # out of range
    return MissionItem(
        int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
        float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
        int(x), int(y), float(msg.z), int(getattr(msg, "mission_type", 0)),
    )  # fmt: skip


class MissionProtocol:
    """Vehicle side of the mission protocol for one vehicle (`navigator` flies the mission)."""

    def __init__(self, mav, navigator, home_frame=None, timeout_s: float = TIMEOUT_S) -> None:
        self.mav = mav
        self.nav = navigator
        self.home_frame = home_frame
        self.timeout_s = timeout_s
        self.upload = None  # dict while an upload runs
        self.counts = {"uploads": 0, "downloads": 0, "errors": 0, "resends": 0}

    # -- entry points --------------------------------------------------------------------------
    def handle(self, msg, now_s: float) -> list:
        t = msg.get_type()
        h = msg.get_header()
        peer = (h.srcSystem, h.srcComponent)
        mt = int(getattr(msg, "mission_type", 0))
        if t == "MISSION_COUNT":
            return self._count(msg, peer, mt, now_s)
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(msg, peer, now_s)
        if t == "MISSION_REQUEST_LIST":
            self.counts["downloads"] += 1
            return [self.mav.mission_count_encode(*peer, len(self._items(mt)), mt)]
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._send_item(msg, peer, mt, as_int=t == "MISSION_REQUEST_INT")
        if t == "MISSION_CLEAR_ALL":
            if mt == MISSION:
                self.nav.set_mission([])
            return [self._ack(peer, m2.MAV_MISSION_ACCEPTED, mt)]
        if t == "MISSION_SET_CURRENT":
            self.nav.set_current(int(msg.seq))
            return [self.mission_current()]
        return []  # MISSION_ACK of a download: nothing to do

    def poll(self, now_s: float) -> list:
        """Re-request the expected item of a stalled upload; cancel after RETRIES."""
        up = self.upload
        if up is None or now_s - up["sent_s"] < self.timeout_s:
            return []
        if up["retries"] >= RETRIES:
            self.upload = None
            self.counts["errors"] += 1
            return [self._ack(up["peer"], m2.MAV_MISSION_OPERATION_CANCELLED, up["type"])]
        up["retries"] += 1
        self.counts["resends"] += 1
        return [self._request(now_s)]

    def mission_current(self):
        nav = self.nav
        n = len(nav.mission)
        return self.mav.mission_current_encode(
            nav.current if n else 0, n, nav.mission_state, 1 if nav.mode.name == "Mission" else 0
        )

    # -- upload --------------------------------------------------------------------------------
    def _count(self, msg, peer, mt, now_s) -> list:
        up = self.upload
        if up is not None and up["peer"] != peer:
            return [self._ack(peer, m2.MAV_MISSION_DENIED, mt)]  # another station is uploading
        n = int(msg.count)
        if mt not in (MISSION, FENCE, RALLY):
            return [self._ack(peer, m2.MAV_MISSION_UNSUPPORTED, mt)]
        if mt != MISSION and n > 0:
            return [self._ack(peer, m2.MAV_MISSION_UNSUPPORTED, mt)]  # no fences / rally points
        if n > MAX_ITEMS:
            return [self._ack(peer, m2.MAV_MISSION_NO_SPACE, mt)]
        if n == 0:
            self.upload = None
            if mt == MISSION:
                self.nav.set_mission([])
            return [self._ack(peer, m2.MAV_MISSION_ACCEPTED, mt)]
        self.upload = {"peer": peer, "type": mt, "n": n, "items": [], "sent_s": now_s, "retries": 0}
        return [self._request(now_s)]

    def _request(self, now_s):
        up = self.upload
        up["sent_s"] = now_s
        return self.mav.mission_request_int_encode(*up["peer"], len(up["items"]), up["type"])

    def _item(self, msg, peer, now_s) -> list:
        up = self.upload
        if up is None or up["peer"] != peer:
            return []  # not uploading (a late duplicate): ignored, as PX4 does
        it = item_from_msg(msg)
        if it.mission_type != up["type"]:
            return [self._abort(m2.MAV_MISSION_INVALID_SEQUENCE)]
        if it.seq != len(up["items"]):
            return [self._request(now_s)]  # duplicate or ahead: ask for the expected one again
        err = check_item(it, self.home_frame)
        if err != m2.MAV_MISSION_ACCEPTED:
            return [self._abort(err)]
        up["items"].append(it)
        up["retries"] = 0
        if len(up["items"]) < up["n"]:
            return [self._request(now_s)]
        self.upload = None
        self.counts["uploads"] += 1
        self.nav.set_mission(up["items"])
        return [self._ack(peer, m2.MAV_MISSION_ACCEPTED, up["type"])]

    def _abort(self, err: int):
        up, self.upload = self.upload, None
        self.counts["errors"] += 1
        return self._ack(up["peer"], err, up["type"])

    # -- download ------------------------------------------------------------------------------
    def _items(self, mt: int) -> list:
        return self.nav.mission if mt == MISSION else []

    def _send_item(self, msg, peer, mt, as_int: bool) -> list:
        items = self._items(mt)
        seq = int(msg.seq)
        if not 0 <= seq < len(items):
            return [self._ack(peer, m2.MAV_MISSION_INVALID_SEQUENCE, mt)]
        it = items[seq]
        cur = 1 if seq == self.nav.current else 0
        args = (it.frame, it.command, cur, it.autocontinue)
        ps = (it.param1, it.param2, it.param3, it.param4)
        if as_int:
            return [self.mav.mission_item_int_encode(*peer, seq, *args, *ps, it.x, it.y, it.z, mt)]
        x, y = it.x / 1e7, it.y / 1e7
        return [self.mav.mission_item_encode(*peer, seq, *args, *ps, x, y, it.z, mt)]

    def _ack(self, peer, result: int, mt: int):
        return self.mav.mission_ack_encode(peer[0], peer[1], result, mt)
