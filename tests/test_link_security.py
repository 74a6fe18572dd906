"""hexftc.link.security without processes: key files (MAVProxy's derivation as the oracle),
signature checks and replay protection against pymavlink's own signing, the peer/ids rules of
the three links, sample-time plausibility, and a fuzz of every message type of the dialect
through the gates and the shells' handlers (no field value may raise)."""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import random
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from hexftc.link import security, transport, wire
from hexftc.model.sensing import AttitudeSample, GpsSample, ImuSample

ROOT = Path(__file__).resolve().parent.parent
import fuzz_link  # noqa: E402

m2 = wire.mavlink2
PASS = "correct-horse-battery-staple"
SECRET = hashlib.sha256(PASS.encode()).digest()
BASE = 30000  # gates only compare addresses; nothing is bound in these tests
PLANT = ("127.0.0.1", BASE)
COMPANION = ("127.0.0.1", BASE + 1)
GCS = ("127.0.0.1", 14550)


def key_file(tmp_path, text=PASS + "\n", mode=0o600) -> Path:
    p = tmp_path / "signing.key"
    p.write_text(text)
    p.chmod(mode)
    return p


def signer(sysid, compid, secret=SECRET, link_id=7):
    mav = wire.make_mav(sysid, compid)
    security.sign_outgoing(mav, secret, link_id)
    return mav


def parse(pkt: bytes):
    (msg,) = wire.DatagramParser().parse(pkt)
    return msg


# ---------------------------------------------------------------- key files


def test_secret_is_mavproxys_passphrase_to_key(tmp_path):
    pytest.importorskip("MAVProxy")
    from MAVProxy.modules.mavproxy_signing import SigningModule

    want = SigningModule.passphrase_to_key(None, PASS)  # what `signing key PASS` uses
    assert security.load_signing_key(key_file(tmp_path)) == want == SECRET
    assert security.load_signing_key(key_file(tmp_path, f"  {PASS}\r\n")) == want
    assert security.load_signing_key(None) is None


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644, 0o620, 0o601])
def test_key_file_open_to_group_or_others_refused(tmp_path, mode):
    p = key_file(tmp_path, mode=mode)
    with pytest.raises(security.SigningKeyError) as e:
        security.load_signing_key(p)
    msg = str(e.value)
    assert f"{mode:04o}" in msg and "chmod 600" in msg and "\n" not in msg
    assert PASS not in msg


@pytest.mark.parametrize(
    ("text", "why"), [("", "empty"), ("  \n", "empty"), (b"\xff\xfe", "UTF-8")]
)
def test_key_file_contents_checked(tmp_path, text, why):
    p = tmp_path / "k"
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    p.chmod(0o600)
    with pytest.raises(security.SigningKeyError, match=why):
        security.load_signing_key(p)


def test_key_file_missing_or_not_a_file(tmp_path):
    with pytest.raises(security.SigningKeyError, match="No such file"):
        security.load_signing_key(tmp_path / "nope")
    d = tmp_path / "dir"
    d.mkdir(mode=0o700)
    with pytest.raises(security.SigningKeyError, match="regular file"):
        security.load_signing_key(d)


@pytest.mark.pair
@pytest.mark.parametrize(
    "module", ["hexftc.launch", "sitl.autopilot.node", "hexftc.companion.process"]
)
def test_entry_points_refuse_an_open_key_file_in_one_line(tmp_path, module):
    p = key_file(tmp_path, mode=0o644)
    base = transport.free_port_base()
    cmd = [sys.executable, "-m", module, "--port-base", str(base), "--signing-key", str(p)]
    if module.endswith("launch"):
        cmd += ["--out", str(tmp_path / "out")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "chmod 600" in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert PASS not in r.stderr + r.stdout
    assert not (tmp_path / "out").exists()  # launch refused before starting anything


# ---------------------------------------------------------------- signing


def test_signed_messages_accepted_bad_unsigned_and_replayed_refused():
    gate = security.plant_gcs_gate(SECRET)
    gcs = signer(255, 190)
    pkt = wire.pack(gcs, gcs.param_set_encode(1, 1, b"SIM_MOT2_EFF", 0.5, 9))
    assert pkt[2] & 1  # pymavlink signed it
    assert gate.accept(parse(pkt), GCS)
    assert not gate.accept(parse(pkt), GCS)  # the same packet again: a replay
    bad = bytearray(wire.pack(gcs, gcs.param_set_encode(1, 1, b"SIM_MOT2_EFF", 0.7, 9)))
    bad[-3] ^= 0x40  # one bit of the signature
    assert not gate.accept(parse(bytes(bad)), GCS)
    other = signer(255, 190, secret=hashlib.sha256(b"other").digest())
    assert not gate.accept(parse(wire.pack(other, other.param_set_encode(1, 1, b"X", 0, 9))), GCS)
    plain = wire.make_mav(255, 190)
    assert not gate.accept(parse(wire.pack(plain, plain.param_set_encode(1, 1, b"X", 0, 9))), GCS)
    assert not gate.accept(parse(wire.pack(plain, plain.heartbeat_encode(6, 8, 0, 0, 4))), GCS)
    assert gate.accept(parse(wire.pack(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4))), GCS)
    assert gate.dropped == {
        "replayed_signature": 1,
        "bad_signature": 2,
        "unsigned_command": 1,
        "unsigned": 1,
    }
    assert gate.accepted == 2 and gate.commands.count == 1


def test_forged_huge_timestamp_does_not_lock_a_stream_out():
    """A packet with a bad signature must not move the stream's timestamp (pymavlink 2.4.50's
    check_signature stores it before checking the signature)."""
    gate = security.plant_gcs_gate(SECRET)
    gcs = signer(255, 190, link_id=4)
    first = wire.pack(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4))
    assert gate.accept(parse(first), GCS)
    forged = bytearray(first)
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")  # same stream, far future, bad signature
    assert not gate.accept(parse(bytes(forged)), GCS)
    assert gate.accept(parse(wire.pack(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4))), GCS)
    assert gate.dropped == {"bad_signature": 1}


def test_new_stream_more_than_a_minute_behind_refused():
    gate = security.plant_gcs_gate(SECRET)
    old = signer(255, 190)
    old.signing.timestamp = wire.signing_timestamp_now() - 7_000_000  # 70 s ago
    pkt = old.heartbeat_encode(6, 8, 0, 0, 4).pack(old)  # without wire.pack's clock update
    assert not gate.accept(parse(pkt), GCS)
    assert gate.dropped == {"stale_signature": 1}


def test_fresh_resigns_a_resend_so_it_is_no_replay_and_keeps_seq():
    gate = security.companion_plant_gate(BASE, lockstep=True, secret=SECRET)
    plant = signer(1, 1, link_id=security.LINK_ID_PLANT_COMPANION)
    pk = [
        wire.pack_attitude(plant, AttitudeSample(3000, 0.0, 0.0, 0.0)),
        wire.pack_imu(plant, ImuSample(3000, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0))),
    ]
    for p in pk:
        assert gate.accept(parse(p), PLANT)
    again = security.fresh(plant, pk)
    for a, b in zip(pk, again, strict=True):
        assert a[:-13] == b[:-13] and a[-13:] != b[-13:]  # same message and seq, new signature
        assert gate.accept(parse(b), PLANT)  # the resent sample is taken (same time_usec)
    for p in pk:
        assert not gate.accept(parse(p), PLANT)  # the original bytes are now replays
    joined = security.fresh(plant, [pk[0] + pk[1]])[0]
    assert len(wire.DatagramParser().parse(joined)) == 2
    assert security.fresh(wire.make_mav(1, 1), pk) is pk  # no signing: untouched


def test_pymavlink_verifies_what_we_sign_and_we_verify_what_it_signs():
    """Interoperability both ways with pymavlink's own receive-side check."""
    rx = wire.make_mav(0, 0)
    rx.signing.secret_key = SECRET
    tx = signer(1, 1)
    pkt = bytearray(security.fresh(tx, [wire.pack(tx, tx.heartbeat_encode(2, 0, 0, 0, 4))])[0])
    assert rx.check_signature(pkt, 1, 1)
    gate = security.plant_gcs_gate(SECRET)
    ref = signer(255, 190)
    assert gate.accept(parse(ref.heartbeat_encode(6, 8, 0, 0, 4).pack(ref)), GCS)


# ---------------------------------------------------------------- peers and ids


def test_internal_links_take_only_the_peers_socket_and_ids():
    pc = security.plant_companion_gate(BASE)
    cp = security.companion_plant_gate(BASE, lockstep=True)
    comp, plant, gcs = wire.make_mav(1, 191), wire.make_mav(1, 1), wire.make_mav(255, 190)
    act = parse(wire.pack_u_bar(comp, 0, [0.5] * 6))
    assert pc.admit(COMPANION) and pc.accept(act, COMPANION)
    assert not pc.admit(("127.0.0.1", BASE + 7)) and not pc.accept(act, ("127.0.0.1", 5))
    assert not pc.admit(("10.0.0.2", BASE + 1))
    assert not pc.accept(parse(wire.pack_u_bar(plant, 0, [0.5] * 6)), COMPANION)
    assert pc.dropped == {"foreign_address": 3, "foreign_ids": 1}

    hb = wire.pack(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4))
    assert cp.accept(parse(hb), PLANT)  # routed from a ground station
    gps = wire.gps_to_msg(gcs, GpsSample(0, 47.0, 8.0, 500.0, (0.0, 0.0, 0.0)))
    assert not cp.accept(parse(wire.pack(gcs, gps)), PLANT)  # a fix from a ground station
    assert not cp.accept(parse(wire.pack(comp, comp.heartbeat_encode(6, 8, 0, 0, 4))), PLANT)
    assert not cp.admit(COMPANION)
    assert cp.dropped == {
        "sample_from_foreign_ids": 1,
        "foreign_ids": 1,
        "foreign_address": 1,
    }

    g = security.plant_gcs_gate()
    assert g.admit(("127.0.0.1", 40000)) and not g.admit(("192.168.1.2", 14550))
    assert g.accept(parse(hb), GCS)
    assert not g.accept(parse(wire.pack(plant, plant.heartbeat_encode(6, 8, 0, 0, 4))), GCS)
    assert g.dropped == {"non_loopback_address": 1, "vehicle_ids_from_gcs": 1}


def test_drop_reports_are_rate_limited():
    now = [0.0]
    seen = []
    g = security.Gate("x link", peer=None, sources=lambda *a: None, report=seen.append,
                      clock=lambda: now[0])  # fmt: skip
    for k in range(100):
        now[0] = k * 0.1
        g.drop("foreign_address" if k % 3 else "unsigned")
    assert len(seen) == 2 and seen[0] == "x link dropped 1: unsigned 1"  # at 0 s and 5 s
    assert seen[1].startswith("x link dropped 50: foreign_address 3")
    assert g.as_dict()["dropped_total"] == 100


def test_command_log_one_line_each_then_a_summary(capsys):
    now = [0.0]
    log = security.CommandLog("plant", clock=lambda: now[0])
    gcs = wire.make_mav(255, 190)
    msg = parse(wire.pack(gcs, gcs.param_set_encode(1, 1, b"SIM_MOT2_EFF", 0.5, 9)))
    for _ in range(25):
        log.log(msg, GCS, True)
    now[0] = 1.5
    log.log(msg, GCS, False)
    err = capsys.readouterr().err.splitlines()
    assert len(err) == security.COMMAND_LOG_BURST + 2 and log.count == 26
    assert err[0] == (
        "plant: accepted PARAM_SET from 255:190 at 127.0.0.1:14550 (signed): target_system=1 "
        "target_component=1 param_id=SIM_MOT2_EFF param_value=0.5 param_type=9"
    )
    assert err[-2] == "plant: 5 more commands accepted (see the tlog)"
    assert "(unsigned)" in err[-1]


def test_companion_logs_ground_station_targets_not_the_plants_own(capsys):
    """The plant's own position targets (scenario, navigator legs at 10 Hz) are accepted but not
    logged by the companion; a ground station's, routed through the plant, is."""
    cp = security.companion_plant_gate(BASE, lockstep=True)
    plant, gcs = wire.make_mav(1, 1), wire.make_mav(255, 190)
    for mav in (plant, plant, gcs):
        msg = wire.position_target_to_msg(mav, 0, (1.0, 2.0, -3.0), 0.0, wire.COMPID_COMPANION)
        assert cp.accept(parse(wire.pack(mav, msg)), PLANT)
    err = capsys.readouterr().err.splitlines()
    assert cp.accepted == 3 and cp.commands.count == 1
    assert len(err) == 1 and "SET_POSITION_TARGET_LOCAL_NED from 255:190" in err[0]


# ---------------------------------------------------------------- sample times


def _imu(mav, t_us):
    return parse(wire.pack_imu(mav, ImuSample(t_us, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0))))


def _att(mav, t_us):
    return parse(wire.pack_attitude(mav, AttitudeSample(t_us, 0.0, 0.0, 0.0)))


def test_sample_times_lockstep():
    st = security.SampleTimes(lockstep=True)
    plant = wire.make_mav(1, 1)
    P = wire.PERIOD_US
    assert st.problem(_imu(plant, 20 * P)) is None  # a companion may join mid-flight
    assert st.problem(_imu(plant, 20 * P)) is None  # the same sample again: a resend
    assert st.problem(_imu(plant, 19 * P)) == "time_backwards"
    assert st.problem(_imu(plant, 20 * P + 30_000)) == "time_ahead"  # 30 ms ahead
    assert st.problem(_imu(plant, 2**62)) == "time_out_of_range"
    assert st.problem(_imu(plant, 2**63)) == "time_out_of_range"
    assert st.problem(_att(plant, 21 * P)) is None
    assert st.problem(_att(plant, 20 * P + security.MAX_AHEAD_US + 1000)) == "time_ahead"
    assert st.problem(_att(plant, 20 * P)) == "time_backwards"
    assert st.problem(_imu(plant, 21 * P)) is None
    assert st.problem(_imu(plant, 21 * P + security.MAX_AHEAD_US)) is None  # the bound itself
    assert st.problem(_imu(plant, 21 * P + 2 * security.MAX_AHEAD_US + 1)) == "time_ahead"


def test_sample_times_realtime_allow_the_wall_time_since_the_last_sample():
    now = [100.0]
    st = security.SampleTimes(lockstep=False, clock=lambda: now[0])
    plant = wire.make_mav(1, 1)
    assert st.problem(_imu(plant, 0)) is None
    now[0] += 0.5  # half a second of lost datagrams
    assert st.problem(_imu(plant, 500_000)) is None
    now[0] += 0.01
    assert st.problem(_imu(plant, 500_000 + 60_000)) == "time_ahead"  # 60 ms in 10 ms


@pytest.mark.parametrize(
    ("t_us", "why"),
    [(6000, None), (3000, "duplicate"), (2000, "duplicate"), (6001, "time_ahead"),
     (9000, "time_ahead"), (2**63, "time_ahead"), (4500, "time_unknown")],
)  # fmt: skip
def test_answer_problem(t_us, why):
    outstanding = {6000: 0.0}  # sent, unanswered; the last answer was to 3000
    assert security.answer_problem(t_us, 3000, outstanding) == why
    assert security.answer_problem(5, -1, {}) == "time_ahead"


# ---------------------------------------------------------------- fuzz: every message type


def _companion_node(tmp_path):
    from hexftc.companion.process import CompanionNode

    args = argparse.Namespace(
        scenario=None, lockstep=True, port_base=transport.free_port_base(), allocator=None,
        nss=None, trace=None, stats=None, idle_exit=30.0, factory=None,
        signing_key=None,
    )  # fmt: skip
    return CompanionNode(args)


def _plant_node(tmp_path):
    from sitl.autopilot.node import PlantNode

    args = argparse.Namespace(
        scenario=None, lockstep=True, port_base=transport.free_port_base(), gcs=["none"],
        duration=None, seed=None, tlog=str(tmp_path / "t.tlog"), trace=None, stats=None,
        start_timeout=1.0, link_timeout=1.0, factory="mavlink_standins", signing_key=None,
    )  # fmt: skip
    return PlantNode(args)


@pytest.fixture
def standins_on_path():
    p = str(ROOT / "tests")
    sys.path.insert(0, p)
    yield
    sys.path.remove(p)


def _random_fields(rng, cls, t, src=(1, 1)):
    """A `cls` packet stamped `t` whose other fields are random bits (floats: any value)."""
    raw = bytearray(rng.randbytes(cls.unpacker.size))
    t_size = 8 if cls.fieldtypes[0] == "uint64_t" else 4
    raw[:t_size] = int(t).to_bytes(t_size, "little")
    if cls is m2.MAVLink_actuator_output_status_message:
        raw[8:12] = (wire.active_mask(6) if rng.random() < 0.8 else 7).to_bytes(4, "little")
        if rng.random() < 0.5:  # in range, to reach the plant's command path
            raw[12:36] = struct.pack("<6f", *(rng.random() for _ in range(6)))
    if cls is m2.MAVLink_global_position_int_message and rng.random() < 0.7:
        raw[4:12] = struct.pack("<ii", rng.randrange(-9 * 10**8, 9 * 10**8), 8 * 10**7)
    return fuzz_link.frame(cls.id, bytes(raw), src, rng.randrange(256))


def _random_target(rng):
    """SET_POSITION_TARGET_LOCAL_NED to the companion, frame and mask valid, floats random."""
    cls = m2.MAVLink_set_position_target_local_ned_message
    vals = [rng.randrange(2**32)] + list(struct.unpack("<11f", rng.randbytes(44)))
    if rng.random() < 0.5:
        vals[1:4] = [rng.uniform(-1e4, 1e4) for _ in range(3)]
    vals += [wire.POS_YAWRATE_TYPE_MASK, 1, 191, 1]
    return fuzz_link.frame(cls.id, cls.unpacker.pack(*vals), (1, 1), rng.randrange(256))


def test_every_message_type_with_random_fields_never_raises(tmp_path, standins_on_path):
    """Each id of the dialect, random payloads (NaN, extremes) with good CRCs, through the
    parser, the gates and the handlers of both shells, from the right peers and ids."""
    rng = random.Random(11)
    comp = _companion_node(tmp_path)
    plant = _plant_node(tmp_path)
    sent = []
    comp.send = sent.extend  # every packet the companion would send the plant
    try:
        cb, pb = comp.args.port_base, plant.args.port_base
        c_peer, p_peer = ("127.0.0.1", cb), ("127.0.0.1", pb + 1)
        n = {"companion": 0, "plant_c": 0, "plant_g": 0, "plant_raw": 0}
        from hexftc.companion.process import RAW_IDS as RAW_C
        from sitl.autopilot.routing import RAW_IDS as RAW_P

        for msg_id in fuzz_link._MSG_IDS:
            for _ in range(4):
                for src, where in (((1, 1), "companion"), ((1, 191), "plant_c"),
                                   ((255, 190), "plant_g"), ((255, 190), "companion")):  # fmt: skip
                    data = fuzz_link.random_message(rng, src, msg_id)
                    if where == "companion":
                        for msg in comp.parser.parse(data):
                            if comp.gate.accept(msg, c_peer):
                                n[where] += 1
                                if comp.handle(msg) and comp.att is not None:
                                    comp.step(comp.imu, 0.0)
                    elif where == "plant_c":
                        for msg in plant.parser_c.parse(data):
                            if plant.gate_c.accept(msg, p_peer):
                                plant.router.from_companion(msg)
                                n[where] += 1
                    else:
                        for msg in plant.parser_g.parse(data):
                            if plant.gate_g.accept(msg, ("127.0.0.1", 14550)):
                                plant.router.from_gcs(msg)
                                n[where] += 1
        # samples with random field values at plausible times: decoded, stepped, or dropped
        steps0 = comp.steps
        t0 = comp.gate.times.last["HIGHRES_IMU"] + wire.PERIOD_US
        for k in range(300):
            t = t0 + k * wire.PERIOD_US
            pk = [_random_fields(rng, m2.MAVLink_attitude_message, t // 1000, (1, 1))]
            if k % 3 == 0:
                pk.append(_random_fields(rng, m2.MAVLink_global_position_int_message, t // 1000))
            if k % 7 == 0:
                pk.append(_random_target(rng))
            pk.append(_random_fields(rng, m2.MAVLink_highres_imu_message, t))
            if k % 2 == 0:
                pk[0] = wire.pack_attitude(comp.mav, AttitudeSample(t, 0.1, -0.1, 1.0))
            raw = k % 2 == 1  # every other sample through the shells' raw hot path
            for msg in comp.parser.parse(b"".join(pk), RAW_C if raw else ()):
                if type(msg) is tuple:
                    if comp.gate.accept_raw(msg) and comp.handle_raw(msg) and comp.att:
                        comp.step(comp.imu, 0.0)
                elif comp.gate.accept(msg, c_peer) and comp.handle(msg) and comp.att is not None:
                    comp.step(comp.imu, 0.0)
            plant.link.sent_wall[t] = 0.0  # outstanding: the answer's time is plausible
            act = _random_fields(rng, m2.MAVLink_actuator_output_status_message, t, (1, 191))
            for msg in plant.parser_c.parse(act, RAW_P if raw else ()):
                if type(msg) is tuple:
                    if plant.gate_c.accept_raw(msg):
                        n["plant_raw"] += 1
                        plant.router.answer(msg[1], msg[2], msg[3])
                elif plant.gate_c.accept(msg, p_peer):
                    plant.router.from_companion(msg)
        assert comp.steps - steps0 > 50, (comp.dropped, comp.gate.as_dict())
        # forged samples from the right socket: clipped to a plausible clock, never a crash
        for t in (2**62, 2**63 - 1, 2**64 - 1):
            for msg in comp.parser.parse(fuzz_link.forged_imu(t)):
                assert not comp.gate.accept(msg, c_peer)
        assert all(0.0 <= u <= 1.0 for u in plant.u_bar) and all(map(math.isfinite, plant.u_bar))
        assert n["plant_g"] > 100 and n["plant_c"] > 100 and n["companion"] > 10, n
        assert n["plant_raw"] > 50, n
    finally:
        comp.close()
        plant.close()
    acts = [m for m in wire.DatagramParser().parse(b"".join(sent))
            if m.get_type() == "ACTUATOR_OUTPUT_STATUS"]  # fmt: skip
    assert len(acts) == comp.steps > 50
    for m in acts:  # every command finite in [0, 1], whatever the controller was fed
        u = wire.msg_to_u_bar(m)
        assert all(0.0 <= x <= 1.0 for x in u)


@pytest.mark.pair
def test_fuzzer_refuses_non_loopback_and_bounds(tmp_path):
    tool = ROOT / "tools" / "fuzz_link.py"
    for extra in (["--host", "10.1.2.3"], ["--host", "example.com"], ["--count", "2000000"]):
        r = subprocess.run(
            [sys.executable, str(tool), "--port-base", "20000", *extra],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    with pytest.raises(ValueError, match="loopback"):
        fuzz_link.Fuzzer(20000, host="127.0.0.2")


def test_fuzzer_frames_are_valid_crc_messages():
    rng = random.Random(3)
    parser = wire.DatagramParser(fast=False)
    msgs = parser.parse(fuzz_link.forged_act(2**63) + fuzz_link.forged_imu(2**62))
    assert [m.get_type() for m in msgs] == ["ACTUATOR_OUTPUT_STATUS", "HIGHRES_IMU"]
    assert msgs[0].time_usec == 2**63 and msgs[1].time_usec == 2**62
    fix = fuzz_link.forged_fix((470_000_000, 80_000_000, 510_000, 10_000), 5.0, 1234)
    (g,) = parser.parse(fix)
    assert g.lat - 470_000_000 == round(5.0 / 111_320.0 * 1e7) and g.time_boot_ms == 1234
    ok = 0
    for msg_id in fuzz_link._MSG_IDS:
        ok += len(parser.parse(fuzz_link.random_message(rng, (1, 1), msg_id)))
    assert ok >= 0.95 * len(fuzz_link._MSG_IDS) and parser.bad <= 0.05 * len(fuzz_link._MSG_IDS)
    assert os.path.basename(fuzz_link.__file__) == "fuzz_link.py"


@pytest.mark.pair
def test_launch_passes_the_key_files_path_never_the_key(tmp_path):
    from hexftc import launch

    p = argparse.ArgumentParser()
    launch.add_arguments(p)
    key = key_file(tmp_path)
    args = p.parse_args(["--out", str(tmp_path), "--signing-key", str(key)])
    for cmd in launch._commands(args, tmp_path):
        assert cmd[cmd.index("--signing-key") + 1] == str(key.resolve())
        joined = " ".join(cmd)
        assert PASS not in joined and SECRET.hex() not in joined


# ---------------------------------------------------------------- the raw sample path


def _raw_key(item):
    """What a shell reads of an accepted packet: type, header fields, bytes, values."""
    if type(item) is tuple:
        msg_id, values, sysid, compid, seq, flags, pkt = item
        return (wire.RAW_NAMES[msg_id], sysid, compid, seq, flags, bytes(pkt), repr(values))
    h, w = item.get_header(), wire._FAST_DECODE[item.get_msgId()]
    values = tuple(w.values(item))
    return (item.get_type(), h.srcSystem, h.srcComponent, h.seq, h.incompat_flags,
            bytes(item.get_msgbuf()), repr(values))  # fmt: skip


def _converted(f, arg):
    try:
        return repr(f(arg))
    except wire.MavlinkInputError as exc:
        return f"raises {exc}"


@pytest.mark.parametrize("secret", [None, SECRET])
def test_raw_sample_path_equals_the_message_path(secret):
    """The shells' hot path (`parse(data, raw_ids)`, `Gate.accept_raw`, `LinkStats.on_seq`,
    the `*_from_values` converters) against the message objects' path on the same traffic:
    random field values (NaN, extremes), good / wrong / no signatures, foreign ids, replays,
    corrupted and cut datagrams, times forward, backward and far ahead. Same packets accepted,
    same drops by reason, same samples (or the same error), same link counts."""
    rng = random.Random(19)
    raw_ids = frozenset(wire.RAW_NAMES)
    key, wrong = (secret, hashlib.sha256(b"other").digest()) if secret else (None, None)
    links = []
    for _ in range(2):  # [message path, raw path]
        links.append((
            wire.DatagramParser(),
            security.companion_plant_gate(BASE, True, secret),
            security.plant_companion_gate(BASE, secret),
            transport.LinkStats(),
        ))  # fmt: skip
    senders = {(1, 1): signer(1, 1, key or SECRET), (1, 191): signer(1, 191, key or SECRET)}
    forgers = {(1, 1): signer(1, 1, wrong or SECRET, 9), (2, 1): signer(2, 1, key or SECRET, 4)}
    dec = wire.DatagramParser()
    converters = {
        "HIGHRES_IMU": (wire.msg_to_imu, wire.imu_from_values),
        "ATTITUDE": (wire.msg_to_attitude, wire.attitude_from_values),
        "GLOBAL_POSITION_INT": (wire.msg_to_gps, wire.gps_from_values),
        "ACTUATOR_OUTPUT_STATUS": (lambda m: wire.msg_to_u_bar(m, 6),
                                   lambda t: wire.u_bar_from_values(t, 6)),
    }  # fmt: skip
    classes = (
        m2.MAVLink_highres_imu_message,
        m2.MAVLink_attitude_message,
        m2.MAVLink_global_position_int_message,
        m2.MAVLink_actuator_output_status_message,
    )
    n_accepted, t_us, last = 0, 3000, b""
    for k in range(3000):
        t_us += 1000 if rng.random() < 0.9 else -rng.randrange(0, 4) * wire.PERIOD_US
        ahead = rng.choice((10**6, 2**40)) if rng.random() < 0.02 else 0  # this datagram only
        pk = []
        n_pk = rng.randrange(1, 5)
        for j in range(n_pk):
            cls = rng.choice(classes)
            src = rng.choice(((1, 1), (1, 1), (1, 191), (2, 1), (1, 7)))
            if j == n_pk - 1 and rng.random() < 0.7:  # mostly the plant's last packet: its clock
                cls, src = m2.MAVLink_highres_imu_message, (1, 1)
            t = t_us + ahead
            t = t if cls.fieldtypes[0] == "uint64_t" else t // 1000 % 2**32
            data = _random_fields(rng, cls, max(0, t), src)
            how = rng.random()
            if secret is not None and how < 0.85 or secret is None and how < 0.1:
                (m,) = dec.parse(data)
                mav = (forgers if how < 0.1 and src in forgers else senders).get(src)
                data = wire.pack(mav, m) if mav is not None else data
            pk.append(data)
        data = b"".join(pk)
        what = rng.random()
        if what < 0.05:
            data = last  # a replayed datagram
        elif what < 0.1:
            b = bytearray(data)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            data = bytes(b)
        elif what < 0.13:
            data = data[: rng.randrange(1, len(data) + 1)]
        last = data
        got = []
        for path, (parser, gate_c, gate_p, stats) in enumerate(links):
            gate, peer = (gate_c, PLANT) if k % 2 else (gate_p, COMPANION)
            out = []
            for item in parser.parse(data, raw_ids if path else ()):
                ok = gate.accept_raw(item) if type(item) is tuple else gate.accept(item, peer)
                if not ok:
                    continue
                if type(item) is tuple:
                    stats.on_seq(item[2], item[3], item[4])
                    conv = converters[wire.RAW_NAMES[item[0]]][1]
                    out.append((_raw_key(item), _converted(conv, item[1])))
                else:
                    stats.on_message(item)
                    conv = converters.get(item.get_type(), (repr,))[0]
                    out.append((_raw_key(item), _converted(conv, item)))
            got.append(out)
        assert got[0] == got[1], k
        n_accepted += len(got[0])
    (pa, ca, pla, sa), (pb, cb, plb, sb) = links
    assert ca.as_dict() == cb.as_dict() and pla.as_dict() == plb.as_dict()
    assert ca.times.last == cb.times.last and sa.as_dict() == sb.as_dict()
    assert pa.bad == pb.bad > 0
    dropped = set(ca.dropped) | set(pla.dropped)
    assert n_accepted > 1000 and {"foreign_ids", "time_backwards", "time_ahead"} <= dropped, (
        ca.dropped,
        pla.dropped,
    )
    if secret is not None:
        assert {"bad_signature", "replayed_signature", "unsigned"} <= dropped, dropped
