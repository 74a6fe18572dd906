"""Wire format of the SITL pair: exact round trips, validation, parser robustness, tlog."""

from __future__ import annotations

import importlib.metadata
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hexftc.link import mavlink_compat, transport, wire
from hexftc.link.gcpacer import GcPacer
from hexftc.model.sensing import (
    AttitudeSample,
    GpsSample,
    ImuSample,
    baro_from_pressure,
    quantize_attitude,
    quantize_gps,
    quantize_imu,
)

m2 = wire.mavlink2
ROOT = Path(__file__).resolve().parent.parent


def _wire(mav, msg):
    """Encode, then parse as a receiver does: the decoded message object."""
    msgs = wire.DatagramParser().parse(wire.pack(mav, msg))
    assert len(msgs) == 1
    return msgs[0]


@pytest.fixture
def mav():
    return wire.make_mav(1, 1)


def test_sensor_round_trip_is_exactly_the_quantised_sample(mav):
    rng = np.random.default_rng(3)
    for _ in range(200):
        t_us = int(rng.integers(0, 10**9)) // 3000 * 3000
        a, g = tuple(rng.normal(0, 10, 3)), tuple(rng.normal(0, 3, 3))
        imu = quantize_imu(ImuSample(t_us, a, g))
        assert wire.msg_to_imu(_wire(mav, wire.imu_to_msg(mav, imu))) == imu
        # with a barometer reading (what sitl.sensors produces: 1 Pa steps, float32 fields)
        baro = baro_from_pressure(float(rng.integers(1000, 120000)))
        imu = quantize_imu(ImuSample(t_us, a, g, baro))
        assert imu.baro == baro
        m = _wire(mav, wire.imu_to_msg(mav, imu))
        assert m.fields_updated == 0x3F | 0x200 | 0x800 | 0x1000
        assert wire.msg_to_imu(m) == imu
        att = quantize_attitude(AttitudeSample(t_us, *rng.uniform(-3.1, 3.1, 3)))
        assert wire.msg_to_attitude(_wire(mav, wire.attitude_to_msg(mav, att, g))) == att
        lat, lon = rng.uniform(-89, 89), rng.uniform(-179, 179)
        v = tuple(rng.normal(0, 20, 3))
        gps = quantize_gps(GpsSample(t_us, lat, lon, rng.uniform(-100, 4000), v))
        back = wire.msg_to_gps(_wire(mav, wire.gps_to_msg(mav, gps, 500.0)))
        assert back == gps


def test_u_bar_round_trip_float32_and_time(mav):
    u = (0.0, 1.0, 0.123456789, 0.5, 0.999999, 1e-9)
    back = wire.msg_to_u_bar(_wire(mav, wire.u_bar_to_msg(mav, 123_456_789, u)))
    assert back == tuple(float(np.float32(x)) for x in u)
    m = _wire(mav, wire.u_bar_to_msg(mav, 123_456_789, u))
    assert m.time_usec == 123_456_789


@pytest.mark.parametrize("bad", [math.nan, math.inf, -0.01, 1.01])
def test_u_bar_out_of_range_never_encoded_nor_decoded(mav, bad):
    u = [0.5] * 6
    u[4] = bad
    with pytest.raises(wire.MavlinkInputError, match=r"u_bar\[4\]"):
        wire.u_bar_to_msg(mav, 0, u)
    raw = mav.actuator_output_status_encode(0, wire.active_mask(6), u + [0.0] * 26)
    with pytest.raises(wire.MavlinkInputError, match=r"actuator\[4\]"):
        wire.msg_to_u_bar(_wire(mav, raw))


def test_u_bar_wrong_active_mask_rejected(mav):
    raw = mav.actuator_output_status_encode(0, 0x0F, [0.5] * 32)
    with pytest.raises(wire.MavlinkInputError, match="active"):
        wire.msg_to_u_bar(_wire(mav, raw))


@pytest.mark.parametrize("n", [4, 8, 12])
def test_u_bar_of_n_rotors_active_bitmask_and_fast_framing(mav, n):
    """N rotors: actuator[0..N-1], `active` the N low bits; the fast framing is the same bytes
    as pymavlink's; a receiver expecting another count refuses it (one line)."""
    u = [round(0.05 + 0.07 * i, 6) for i in range(n)]
    m = _wire(mav, wire.u_bar_to_msg(mav, 42, u))
    assert m.active == (1 << n) - 1 and list(m.actuator[n:]) == [0.0] * (32 - n)
    assert wire.msg_to_u_bar(m, n) == tuple(float(np.float32(x)) for x in u)
    with pytest.raises(wire.MavlinkInputError, match="want 0x3f \\(6 motors\\)"):
        wire.msg_to_u_bar(m, 6)
    ref, fast = wire.make_mav(1, 191), wire.make_mav(1, 191)
    assert wire.pack_u_bar(fast, 42, u) == wire.pack(ref, wire.u_bar_to_msg(ref, 42, u))
    # the companion's unchecked form (its commands clipped to [0, 1]): the same bytes
    unit = wire.make_mav(1, 191)
    assert wire.pack_u_bar_unit(unit, 42, [0.0, *u[1:-1], 1.0]) == wire.pack_u_bar(
        wire.make_mav(1, 191), 42, [0.0, *u[1:-1], 1.0]
    )


def test_non_finite_sensor_fields_rejected(mav):
    m = mav.highres_imu_encode(0, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F)
    with pytest.raises(wire.MavlinkInputError, match="HIGHRES_IMU.acc"):
        wire.msg_to_imu(_wire(mav, m))
    # barometer fields are checked only when fields_updated flags them
    for p, h, temp, what in [
        (math.nan, 500.0, 15.0, "abs_pressure"),
        (0.0, 500.0, 15.0, "abs_pressure"),
        (5000.0, 500.0, 15.0, "abs_pressure"),
        (950.0, math.inf, 15.0, "pressure_alt"),
        (950.0, 1e6, 15.0, "pressure_alt"),
        (950.0, 500.0, math.nan, "temperature"),
    ]:
        m = mav.highres_imu_encode(0, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, p, 0, h, temp, 0x1A3F)
        with pytest.raises(wire.MavlinkInputError, match=f"HIGHRES_IMU.{what}"):
            wire.msg_to_imu(_wire(mav, m))
        m = mav.highres_imu_encode(0, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, p, 0, h, temp, 0x3F)
        assert wire.msg_to_imu(_wire(mav, m)).baro is None
    m = mav.attitude_encode(0, 0.0, math.inf, 0.0, 0, 0, 0)
    with pytest.raises(wire.MavlinkInputError, match="ATTITUDE.pitch"):
        wire.msg_to_attitude(_wire(mav, m))
    m = mav.global_position_int_encode(0, 950_000_000, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(wire.MavlinkInputError, match="lat/lon"):
        wire.msg_to_gps(_wire(mav, m))
    with pytest.raises(wire.MavlinkInputError, match="vx"):
        wire.gps_to_msg(mav, GpsSample(0, 0.0, 0.0, 0.0, (400.0, 0.0, 0.0)))


def test_position_target_round_trip_and_validation(mav):
    m = _wire(mav, wire.position_target_to_msg(mav, 5, (1.5, -2.25, -10.0), 0.25, 191))
    assert wire.msg_to_position_target(m) == ((1.5, -2.25, -10.0), 0.25)
    assert (m.target_system, m.target_component) == (1, 191)
    # yaw rate flagged ignored -> 0
    raw = mav.set_position_target_local_ned_encode(
        0, 1, 191, 1, wire.POS_YAWRATE_TYPE_MASK | 2048, 1, 2, 3, 0, 0, 0, 0, 0, 0, 0, 9.0
    )
    assert wire.msg_to_position_target(_wire(mav, raw)) == ((1.0, 2.0, 3.0), 0.0)
    cases = [
        (dict(x=math.nan), "x"),
        (dict(z=1e6), "z"),
        (dict(yaw_rate=math.inf), "yaw_rate"),
        (dict(frame=6), "coordinate_frame"),
        (dict(mask=wire.POS_YAWRATE_TYPE_MASK | 1), "type_mask"),
    ]
    for kw, field in cases:
        raw = mav.set_position_target_local_ned_encode(
            0, 1, 191, kw.get("frame", 1), kw.get("mask", wire.POS_YAWRATE_TYPE_MASK),
            kw.get("x", 0.0), 0.0, kw.get("z", -1.0), 0, 0, 0, 0, 0, 0, 0,
            kw.get("yaw_rate", 0.0),
        )  # fmt: skip
        with pytest.raises(wire.MavlinkInputError, match=field):
            wire.msg_to_position_target(_wire(mav, raw))


def test_parser_counts_garbage_truncation_bad_crc_and_keeps_good_packets(mav):
    p = wire.DatagramParser()
    good = wire.pack(mav, mav.heartbeat_encode(13, 0, 0, 0, 4))
    assert [m.get_type() for m in p.parse(good + good)] == ["HEARTBEAT", "HEARTBEAT"]
    assert p.bad == 0
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert p.parse(bytes(bad_crc)) == []
    assert p.bad == 1
    assert p.parse(good[:-3]) == []  # truncated by the datagram end
    assert p.bad == 2
    # the truncated tail must not poison the next datagram
    assert [m.get_type() for m in p.parse(good)] == ["HEARTBEAT"]
    rng = np.random.default_rng(0)
    for _ in range(300):
        p.parse(rng.bytes(int(rng.integers(1, 300))))  # never raises
    assert p.bad > 2
    assert [m.get_type() for m in p.parse(b"\x00\x01" + good)] == ["HEARTBEAT"]


def test_link_stats_counts_sequence_gaps_and_duplicates(mav):
    st = transport.LinkStats()
    p = wire.DatagramParser()
    pk = [wire.pack(mav, mav.heartbeat_encode(13, 0, 0, 0, 4)) for _ in range(300)]
    keep = [k for k in range(300) if k % 10 != 5]  # 30 lost, across a seq wrap at 256
    for k in keep:
        st.on_message(p.parse(pk[k])[0])
    st.on_message(p.parse(pk[keep[-1]])[0])  # a resent datagram
    assert st.as_dict() == {"received": len(keep) + 1, "lost": 30, "duplicates": 1}


def test_tlog_write_many_equals_writes_with_one_time(tmp_path, mav):
    pk = [wire.pack(mav, wire.u_bar_to_msg(mav, k * 3000, [0.1 * k] * 6)) for k in range(5)]
    a, b = transport.TlogWriter(tmp_path / "a.tlog"), transport.TlogWriter(tmp_path / "b.tlog")
    for p in pk:
        a.write(1_700_000_000_000_000, p)
    b.write_many(1_700_000_000_000_000, pk)
    a.close()
    b.close()
    assert a.records == b.records == 5
    assert (tmp_path / "a.tlog").read_bytes() == (tmp_path / "b.tlog").read_bytes()


def test_tlog_readable_by_pymavlink(tmp_path, mav):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    path = tmp_path / "x.tlog"
    w = transport.TlogWriter(path)
    t0 = 1_700_000_000_000_000
    n_bytes = 0
    for k in range(50):
        imu = ImuSample(k * 3000, (0.0, 0.0, -9.8), (0.0, 0.0, 0.01 * k))
        a = wire.pack(mav, wire.imu_to_msg(mav, imu))
        b = wire.pack(mav, wire.u_bar_to_msg(mav, k * 3000, [0.5] * 6))
        w.write(t0 + k * 3000, a)
        w.write(t0 + k * 3000 + 100, b)
        n_bytes += 16 + len(a) + len(b)
    w.close()
    assert path.stat().st_size == n_bytes  # 8-byte timestamp + raw packet, nothing else
    log = mavutil.mavlink_connection(str(path))
    got = []
    while (m := log.recv_match()) is not None:
        got.append((m.get_type(), m._timestamp, getattr(m, "time_usec", None)))
    assert len(got) == 100
    assert got[0] == ("HIGHRES_IMU", pytest.approx(t0 * 1e-6), 0)
    assert got[-1][0] == "ACTUATOR_OUTPUT_STATUS" and got[-1][2] == 49 * 3000
    assert got[-1][1] == pytest.approx((t0 + 49 * 3000 + 100) * 1e-6, abs=1e-6)


@pytest.mark.parametrize(
    "url, want",
    [("udp:127.0.0.1:14550", ("127.0.0.1", 14550)), ("localhost:1", ("127.0.0.1", 1))],
)
def test_parse_udp_url(url, want):
    assert transport.parse_udp_url(url) == want


@pytest.mark.parametrize("url", ["udp:127.0.0.1", "udp:127.0.0.1:0", "udp:example.com:5", "x"])
def test_parse_udp_url_rejects(url):
    with pytest.raises(ValueError, match="ground-station URL"):
        transport.parse_udp_url(url)


# ---------------------------------------------------------------- fast path == pymavlink


def _random_sample(rng, k):
    t_us = int(rng.integers(0, 2**40))
    if k % 9 == 0:  # all-zero tail: MAVLink 2 trailing-zero truncation
        return ImuSample(t_us, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), [0.5] * 5 + [0.0]
    a, g = tuple(rng.normal(0, 10, 3)), tuple(rng.normal(0, 3, 3))
    u = list(rng.uniform(0, 1, 6))
    baro = baro_from_pressure(float(rng.integers(1000, 120000))) if k % 2 else None
    return ImuSample(t_us, a, g, baro), u


def test_fast_encoders_give_pymavlinks_bytes_and_sequence():
    rng = np.random.default_rng(11)
    fast, ref = wire.make_mav(1, 1), wire.make_mav(1, 1)
    for k in range(600):  # > 256: sequence wrap
        imu, u = _random_sample(rng, k)
        att = AttitudeSample(int(rng.integers(0, 2**32)) * 1000, *rng.uniform(-3.2, 3.2, 3))
        g = imu.gyro_frd_rad_s
        assert wire.pack_imu(fast, imu) == wire.pack(ref, wire.imu_to_msg(ref, imu))
        assert wire.pack_attitude(fast, att, g) == wire.pack(ref, wire.attitude_to_msg(ref, att, g))
        assert wire.pack_u_bar(fast, imu.time_us, u) == wire.pack(
            ref, wire.u_bar_to_msg(ref, imu.time_us, u)
        )
        assert fast.seq == ref.seq


@pytest.mark.parametrize("bad", [math.nan, -0.01, 1.01, math.inf])
def test_fast_u_bar_encoder_validates_like_the_message_one(mav, bad):
    u = [0.5] * 6
    u[2] = bad
    with pytest.raises(wire.MavlinkInputError, match=r"u_bar\[2\]"):
        wire.pack_u_bar(mav, 0, u)
    assert mav.seq == 0


def test_fast_encoders_sign_as_pymavlink():
    """A signing `mav`: the fast encoders give pymavlink's signed bytes (link id, timestamp,
    signature), and both advance the sequence and the signing timestamp alike."""
    fast, ref = wire.make_mav(1, 1), wire.make_mav(1, 1)
    for m in (fast, ref):
        m.signing.secret_key = bytes(range(32))
        m.signing.sign_outgoing = True
        m.signing.link_id = 9
        m.signing.timestamp = 1 << 46  # ahead of the clock, which `wire.pack` keeps it at
    rng = np.random.default_rng(4)
    for k in range(300):
        imu, u = _random_sample(rng, k)
        att = AttitudeSample(imu.time_us // 1000 * 1000, *rng.uniform(-3.2, 3.2, 3))
        got = wire.pack_imu(fast, imu)
        assert got == wire.pack(ref, wire.imu_to_msg(ref, imu))
        assert got[2] & m2.MAVLINK_IFLAG_SIGNED and got[-13] == 9
        got = wire.pack_attitude(fast, att, imu.gyro_frd_rad_s)
        assert got == wire.pack(ref, wire.attitude_to_msg(ref, att, imu.gyro_frd_rad_s))
        assert wire.pack_u_bar(fast, imu.time_us, u) == wire.pack(
            ref, wire.u_bar_to_msg(ref, imu.time_us, u)
        )
        assert (fast.seq, fast.signing.timestamp) == (ref.seq, ref.signing.timestamp)


def _msg_key(m):
    h = m.get_header()
    fields = tuple((f, repr(getattr(m, f))) for f in m.get_fieldnames())
    return (
        m.get_type(),
        fields,
        (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent),
        type(m.get_msgbuf()),
        bytes(m.get_msgbuf()),
        bytes(m.get_payload()),
        m.get_crc(),
        m.get_signed(),
    )


def test_fast_parser_equals_pymavlink_parser_on_good_bad_and_foreign_traffic():
    """Random datagrams of hot and other packets, corrupted, truncated, signed, MAVLink 1."""
    rng = np.random.default_rng(5)
    mav = wire.make_mav(1, 191)
    signer = wire.make_mav(1, 1)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    fast, ref = wire.DatagramParser(), wire.DatagramParser(fast=False)
    n_msgs = 0
    for k in range(1500):
        imu, u = _random_sample(rng, k)
        att = AttitudeSample(imu.time_us // 1000 * 1000, *rng.uniform(-3.2, 3.2, 3))
        gps = GpsSample(imu.time_us, *rng.uniform(-80, 80, 2), 500.0, (1.0, -2.0, 0.5))
        pool = [
            wire.pack_imu(mav, imu),
            wire.pack_attitude(mav, att, imu.gyro_frd_rad_s),
            wire.pack_u_bar(mav, imu.time_us, u),
            wire.pack(mav, wire.gps_to_msg(mav, gps, 400.0)),
            wire.pack(mav, mav.heartbeat_encode(13, 0, 0, 0, 4)),
            wire.pack(mav, mav.statustext_encode(4, b"hello")),
            wire.pack(signer, wire.imu_to_msg(signer, imu)),
            wire.pack_u_bar(signer, imu.time_us, u),
            wire.pack(signer, signer.heartbeat_encode(13, 0, 0, 0, 4)),
            wire.imu_to_msg(mav, imu).pack(mav, force_mavlink1=True),
        ]
        parts = [bytearray(pool[j]) for j in rng.integers(0, len(pool), rng.integers(1, 5))]
        what = k % 6
        j = int(rng.integers(0, len(parts)))
        if what == 1:  # one flipped byte anywhere in a packet (CRC, header or payload)
            parts[j][int(rng.integers(0, len(parts[j])))] ^= 1 << int(rng.integers(0, 8))
        elif what == 2:
            parts.insert(j, bytearray(rng.bytes(int(rng.integers(1, 20)))))  # garbage
        data = b"".join(parts)
        if what == 3:
            data = data[: int(rng.integers(1, len(data) + 1))]  # cut by the datagram end
        got, want = fast.parse(data), ref.parse(data)
        assert [_msg_key(m) for m in got] == [_msg_key(m) for m in want]
        assert fast.bad == ref.bad
        n_msgs += len(want)
    assert n_msgs > 2000 and ref.bad > 300  # the cases were exercised


def test_gc_pacer_collects_cycles_only_at_tick_and_restores_gc():
    import gc
    import weakref

    class Node:
        pass

    enabled = gc.isenabled()
    pacer = GcPacer()
    try:
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        a = Node()
        a.self = a  # a reference cycle: only the collector frees it
        ref = weakref.ref(a)
        del a
        junk = [[] for _ in range(3 * gc.get_threshold()[0])]  # net allocations past gen 0's
        assert ref() is not None  # no automatic collection while paced
        pacer.tick()
        assert ref() is None and sum(pacer.collections) == 1
        del junk
        pacer.tick()  # below the threshold again: nothing to do
        assert sum(pacer.collections) == 1
    finally:
        pacer.close()
        gc.unfreeze()
    assert gc.isenabled() == enabled


# ---------------------------------------------------------------- pymavlink internals (adapter)
# hexftc.link.mavlink_compat is the one place that relies on pymavlink below its public API;
# these fail if an installed pymavlink changes what it relies on.


def _state(m) -> dict:
    """Every instance attribute of a message, the header by value."""
    return {k: vars(v) if isinstance(v, m2.MAVLink_header) else v for k, v in vars(m).items()}


def test_pymavlink_internals_decoded_message_attributes():
    """The fast decoder sets on a message exactly the attributes `MAVLink.decode` sets."""
    rng = np.random.default_rng(2)
    plain, signer = wire.make_mav(1, 191), wire.make_mav(1, 1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True  # signed packets, decoded without a key
    for k in range(80):
        mav = signer if k % 2 else plain
        imu, u = _random_sample(rng, k)
        att = AttitudeSample(imu.time_us // 1000 * 1000, *rng.uniform(-3.2, 3.2, 3))
        gps = GpsSample(imu.time_us, *rng.uniform(-80, 80, 2), 500.0, (1.0, -2.0, 0.5))
        for pkt in (
            wire.pack_imu(mav, imu),
            wire.pack_attitude(mav, att, imu.gyro_frd_rad_s),
            wire.pack_u_bar(mav, imu.time_us, u),
            wire.pack(mav, wire.gps_to_msg(mav, gps, 400.0)),
        ):
            (fast,) = wire.DatagramParser().parse(pkt)
            ref = wire.make_mav(0, 0).decode(bytearray(pkt))
            assert fast.get_header().incompat_flags == k % 2
            assert type(fast) is type(ref)
            assert _state(fast) == _state(ref), ref.get_type()


def test_pymavlink_internals_parser_reset_leaves_a_fresh_parser():
    """After `reset_parser`, every plain attribute of a MAVLink parser is as a new one's
    (counters and start time aside): a new piece of parse state would show up here."""
    src = wire.make_mav(1, 1)
    good = wire.pack(src, src.heartbeat_encode(13, 0, 0, 0, 4))
    mav, fresh = wire.make_mav(0, 0), wire.make_mav(0, 0)
    mav.parse_buffer(b"\x01\x02" + good + good[:-3])  # garbage, a packet, a cut-off one
    assert mav.buf_len() > 0
    mavlink_compat.reset_parser(mav)
    plain = (int, float, bool, str, bytes, bytearray, type(None))
    a, b = vars(mav), vars(fresh)
    assert set(a) == set(b)
    differ = [
        k
        for k in a
        if isinstance(b[k], plain) and a[k] != b[k] and not k.startswith("total_")
        and k != "startup_time"
    ]  # fmt: skip
    assert differ == []
    assert [m.get_type() for m in mav.parse_buffer(good)] == ["HEARTBEAT"]


def test_pymavlink_internals_layout_and_crc():
    rng = np.random.default_rng(4)
    for cls in (
        m2.MAVLink_highres_imu_message,
        m2.MAVLink_attitude_message,
        m2.MAVLink_actuator_output_status_message,
        m2.MAVLink_global_position_int_message,
    ):
        lay = mavlink_compat.MessageLayout(cls)
        assert lay.id_lo | lay.id_hi << 16 == cls.id and lay.extra == bytes((cls.crc_extra,))
        assert lay.size == cls.unpacker.size == sum(
            {"uint64_t": 8, "uint32_t": 4, "uint16_t": 2, "float": 4, "int32_t": 4,
             "int16_t": 2, "uint8_t": 1}[t] * n
            for t, n in zip(cls.fieldtypes, cls.lengths, strict=True)
        )  # fmt: skip
    with pytest.raises(TypeError, match="STATUSTEXT"):
        mavlink_compat.MessageLayout(m2.MAVLink_statustext_message)  # char fields
    for _ in range(50):
        buf, extra = rng.bytes(int(rng.integers(1, 300))), rng.bytes(1)
        c = m2.x25crc(buf)
        c.accumulate(extra)
        assert mavlink_compat.crc16(buf, extra) == c.crc


@pytest.mark.pair
def test_dialect_is_explicit_and_the_environment_untouched():
    assert wire.mavlink2.__name__ == "pymavlink.dialects.v20.common"
    assert wire.mavlink2.WIRE_PROTOCOL_VERSION == "2.0"
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    code = (
        "import os, hexftc.link.wire, hexftc.link.transport, hexftc.companion.process, "
        "sitl.autopilot.node; print('MAVLINK20' in os.environ)"
    )
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr[-500:]


def test_installed_pymavlink_is_in_the_pinned_range():
    """The adapter is tested against the installed pymavlink; pyproject pins that range."""
    from packaging.requirements import Requirement

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    (req,) = [Requirement(d) for d in deps if d.startswith("pymavlink")]
    assert req.specifier and "<" in str(req.specifier)  # an upper bound
    assert req.specifier.contains(importlib.metadata.version("pymavlink"))


_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
           "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1),
           "uint64_t": (0, 2**64 - 1), "int64_t": (-2**63, 2**63 - 1)}  # fmt: skip


def _random_value(t: str, rng, zero: bool):
    if t in ("float", "double"):
        return 0.0 if zero else float(rng.normal() * 10.0 ** rng.integers(-3, 4))
    lo, hi = _RANGES[t]
    return 0 if zero else lo + int(rng.integers(0, 2**62)) * (hi - lo) // (2**62 - 1)


def _random_fields(cls, rng, zero_tail: bool) -> list:
    """Random values of every field of `cls` (arrays as lists), or zeros for the last ones."""
    arrays = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # wire order
    vals = []
    for k, (t, name) in enumerate(zip(cls.fieldtypes, cls.fieldnames, strict=True)):
        n, zero = arrays[name], zero_tail and k >= len(cls.fieldtypes) // 2
        one = [_random_value(t, rng, zero) for _ in range(max(n, 1))]
        vals.append(one if n else one[0])
    return vals


def test_pack_equals_pymavlink_for_every_numeric_message_type():
    """`wire.pack` frames numeric messages itself: the bytes pymavlink's `pack` gives, for
    every message type of the dialect without strings, unsigned and signed, with zero tails
    (MAVLink 2 truncation); the others still go through pymavlink."""
    rng = np.random.default_rng(7)
    classes = [c for c in m2.mavlink_map.values() if "char" not in c.fieldtypes]
    assert len(classes) > 100
    for signed in (False, True):
        a, b = wire.make_mav(1, 1), wire.make_mav(1, 1)
        if signed:
            for mav in (a, b):
                mav.signing.secret_key = bytes(range(32))
                mav.signing.sign_outgoing = True
                mav.signing.timestamp = 10**15  # ahead of the clock: the same in both
        for cls in classes:
            for zero_tail in (False, True):
                vals = _random_fields(cls, rng, zero_tail)
                m = cls(*vals)
                b.signing.timestamp = a.signing.timestamp
                want = m.pack(b)
                b.seq = (b.seq + 1) & 0xFF
                assert wire.pack(a, cls(*vals)) == want, cls.msgname
    text = m2.MAVLink_statustext_message(4, b"hello", 0, 0)
    assert wire._layout(type(text)) is None  # strings: pymavlink's pack
    assert wire.pack(wire.make_mav(1, 1), text) == text.pack(wire.make_mav(1, 1))
