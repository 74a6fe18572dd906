"""The one place hexftc reaches into pymavlink below its public API (pinned: pymavlink >=2.4.40,
<2.5 in pyproject.toml).

Dialect: MAVLink 2, `common`, imported explicitly as `pymavlink.dialects.v20.common` (exported
here as `mavlink2`); the standard-mode messages (AVAILABLE_MODES, CURRENT_MODE,
AVAILABLE_MODES_MONITOR) are still in `development` in pymavlink 2.4.x (`mavlink2_dev`: their
generated classes only, packed with a `common` encoder; same bytes as any MAVLink 2 library).
Nothing sets the MAVLINK20 environment variable: it only steers the dialect `pymavlink.mavutil`
loads, and hexftc does not use mavutil (a tool reading our tlogs with mavutil
sets it itself, as the tests do, or lets mavutil switch on the first MAVLink 2 packet).

The fast path of `hexftc.link.wire` needs four things beyond the public API. Each is checked
against the installed pymavlink by tests/test_mavlink_io.py (`test_pymavlink_internals_*`), so a
release that changes one fails there, not on the wire:
1. `MessageLayout(cls)`: a generated message class's wire layout (`id`, `crc_extra`, `unpacker`:
   the payload struct in wire order, `orders`, `lengths`, `fieldtypes`, `msgname`);
2. `crc16(buf, extra)`: the X.25 CRC plus crc_extra byte, as `MAVLink.decode` checks it
   (fastcrc's `mcrf4xx` when pymavlink uses it); `crc_checks_enabled()`: its MAV_IGNORE_CRC;
3. `mark_decoded(...)`: the attributes `MAVLink.decode` sets on a message it decodes
   (`_signed`, `_msgbuf`, `_payload`, `_crc`, `_header`), for a MAVLink 2 packet, unsigned or
   signed (decoded without a key: `_signed` False, the signature left in `_msgbuf`);
4. `reset_parser(mav)`: empty a `MAVLink` parser's byte buffer between datagrams.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2


def __getattr__(name: str):
    """`mavlink2_dev` (the development dialect, ~30 ms of CPU to import) when first asked for:
    the plant's standard-mode telemetry needs it, the companion and the launcher do not."""
    if name == "mavlink2_dev":
        from pymavlink.dialects.v20 import development

        globals()[name] = development
        return development
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


_mcrf4xx = getattr(mavlink2, "mcrf4xx", None)
_x25crc = mavlink2.x25crc
_header = mavlink2.MAVLink_header
_EXPECTED_LENGTH_FRESH = mavlink2.HEADER_LEN_V1 + 2  # what MAVLink.__init__ starts with


class MessageLayout:
    """One generated message class's wire layout, for the fast encoders and decoder."""

    __slots__ = ("cls", "id_lo", "id_hi", "payload", "size", "extra", "fields")

    def __init__(self, cls) -> None:
        if cls.orders != list(range(len(cls.orders))) or any(
            t == "char" for t in cls.fieldtypes
        ):  # the fast decoder assumes wire order = field order and no strings
            raise TypeError(f"{cls.msgname}: not a fast-path message layout")
        self.cls = cls
        self.id_lo, self.id_hi = cls.id & 0xFFFF, cls.id >> 16
        self.payload = cls.unpacker  # struct of the payload in wire order
        self.size = cls.unpacker.size
        self.extra = bytes((cls.crc_extra,))
        # (start, length) in the unpacked tuple of each field (arrays as lists); None: scalars
        self.fields = None if sum(cls.lengths) == len(cls.lengths) else _array_fields(cls)


def _array_fields(cls) -> tuple:
    out, tip = [], 0
    for n in cls.lengths:
        out.append((tip, n))
        tip += n
    return tuple(out)


def crc16(buf: bytes, extra: bytes) -> int:
    """X.25 CRC of `buf` then the crc_extra byte, as pymavlink's `x25crc` computes it."""
    if _mcrf4xx is not None:
        return _mcrf4xx(extra, _mcrf4xx(buf, 0xFFFF))
    c = _x25crc(buf)
    c.accumulate(extra)
    return c.crc


def crc_checks_enabled() -> bool:
    """False when pymavlink was told to ignore CRCs (MAV_IGNORE_CRC): then no fast path."""
    return not mavlink2.MAVLINK_IGNORE_CRC


def mark_decoded(m, pkt: bytearray, crc: int, msg_id: int, incompat_flags: int = 0) -> None:
    """Set on message `m` what `MAVLink.decode` (of a parser without a signing key) sets when
    it decodes the MAVLink 2 packet `pkt` (header bytes: 1 length, 2 incompat flags, 3 compat
    flags, 4 seq, 5 sysid, 6 compid; bit 0 of the incompat flags: 13 signature bytes last)."""
    m._signed = False  # pymavlink: True only after checking the signature with its key
    m._msgbuf = pkt
    sig = 13 if incompat_flags & 1 else 0
    m._payload = pkt[6 : len(pkt) - 2 - sig]  # as decode slices it (from byte 6, in v2 too)
    m._crc = crc
    m._header = _header(msg_id, incompat_flags, pkt[3], pkt[1], pkt[4], pkt[5], pkt[6])


def reset_parser(mav) -> None:
    """Empty `mav`'s receive buffer (a datagram's cut-off tail must not reach the next one)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = _EXPECTED_LENGTH_FRESH
