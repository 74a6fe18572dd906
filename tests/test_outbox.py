"""`transport.Outbox`: ground-station packets batched into datagrams, over real sockets on
127.0.0.1 — every byte arrives, in order, whole packets per datagram, none over the size, and
nothing waits longer than asked."""

from __future__ import annotations

import time

from hexftc.link import transport, wire


def _receiver():
    s = transport.udp_socket(0)
    return s, s.getsockname()


def _drain(sock, wait_s=0.2) -> list[bytes]:
    out, end = [], time.monotonic() + wait_s
    while time.monotonic() < end:
        out += [d for d, _ in transport.recv_all(sock)]
        time.sleep(0.005)
    return out


def test_batches_keep_every_byte_in_order_and_whole_packets():
    rx, addr = _receiver()
    tx = transport.udp_socket(0)
    errors = []
    box = transport.Outbox(tx, [addr], 10.0, lambda: errors.append(1))
    mav = wire.make_mav(1, 1)
    texts = [f"text {k} " + "x" * (k % 40) for k in range(200)]
    packets = [wire.statustext_packets(mav, 6, t)[0] for t in texts]
    for k in range(0, 200, 3):
        box.put(packets[k : k + 3], time.perf_counter())
    box.flush()
    got = _drain(rx)
    assert b"".join(got) == b"".join(packets)  # every byte, in order
    assert all(len(d) <= transport.DATAGRAM_BYTES for d in got)
    assert len(got) == box.datagrams < len(packets) / 5  # batched
    parser = wire.DatagramParser()
    n = sum(len(parser.parse(d)) for d in got)  # each datagram holds whole packets
    assert n == len(packets) and parser.bad == 0 and not errors
    rx.close()
    tx.close()


def test_a_packet_leaves_once_it_has_waited_max_wait():
    rx, addr = _receiver()
    tx = transport.udp_socket(0)
    box = transport.Outbox(tx, [addr], 0.05, lambda: None)
    pkt = wire.statustext_packets(wire.make_mav(1, 1), 6, "hello")[0]
    t0 = time.perf_counter()
    box.put([pkt], t0)
    box.tick(t0 + 0.049)
    assert _drain(rx, 0.05) == []  # not yet due
    box.tick(t0 + 0.051)
    assert _drain(rx) == [pkt]
    box.put([pkt], t0)
    box2 = transport.Outbox(tx, [], 0.0, lambda: None)  # no peers: nothing kept, nothing sent
    box2.put([pkt], t0)
    box2.flush()
    assert box2.datagrams == 0
    rx.close()
    tx.close()
