"""Transport of the SITL pair: UDP sockets on 127.0.0.1, link statistics, the .tlog writer and
the signal-safe run loop of a shell process. The bytes themselves are `hexftc.link.wire`'s.

Ports (`port_base` N, `hexftc.args`): plant <- companion on N, companion on N+1, plant's
ground-station socket on N+2 (it sends to every `--gcs` address and answers whoever talks to it).
"""

from __future__ import annotations

import errno
import os
import signal
import socket
import struct
import sys
import time

from hexftc.model import startup

DEFAULT_GCS_URL = "udp:127.0.0.1:14550"


class LinkStats:
    """Counts received messages and sequence-number gaps (losses) per (sysid, compid)."""

    def __init__(self) -> None:
        self.received = 0
        self.lost = 0
        self.duplicates = 0
        self._last_seq: dict[tuple[int, int], int] = {}

    def on_message(self, msg) -> None:
        h = msg.get_header()
        self.on_seq(h.srcSystem, h.srcComponent, h.seq)

    def on_seq(self, sysid: int, compid: int, seq: int) -> None:
        """`on_message` of a message with these header fields (a raw packet's)."""
        self.received += 1
        key = (sysid, compid)
        last = self._last_seq.get(key)
        if last is not None:
            if seq == last:
                self.duplicates += 1  # a resent datagram
                return
            self.lost += (seq - last - 1) & 0xFF
        self._last_seq[key] = seq

    def as_dict(self) -> dict:
        return {"received": self.received, "lost": self.lost, "duplicates": self.duplicates}


def stats_ms(x) -> dict:
    """n, mean, std, p50, p99, max of a sequence of durations already in ms."""
    import numpy as np

    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return {"n": 0}
    return {
        "n": int(x.size),
        "mean": float(np.mean(x)),
        "std": float(np.std(x)),
        "p50": float(np.percentile(x, 50)),
        "p99": float(np.percentile(x, 99)),
        "max": float(np.max(x)),
    }


# ---------------------------------------------------------------- tlog


class TlogWriter:
    """The standard .tlog: per message an 8-byte big-endian unix time (us) + the raw packet.

    `write` takes the timestamp from the caller (the shell owns the clock) and only appends to
    a BUFFER_BYTES buffer; `tick(t_us)` at the shell's idle point writes it out once per
    FLUSH_SIM_US of simulation time or FLUSH_WALL_S of wall time, whichever comes first, so a
    kill -9 loses at most that much (the OS keeps what was written; a machine crash is not
    covered: no fsync). Between ticks the buffer holds ~100 kB per simulated second, so it
    never fills and the file ends on a record boundary, except if the process dies inside a
    write (mavlogdump.py and pymavlink then stop at the cut record). `close` at exit.
    """

    _ts = struct.Struct(">Q")
    BUFFER_BYTES = 1 << 21
    FLUSH_SIM_US = 1_000_000
    FLUSH_WALL_S = 0.5

    def __init__(self, path) -> None:
        self._f = open(path, "wb", buffering=self.BUFFER_BYTES)  # noqa: SIM115 - closed in close()
        self.records = 0
        self.flushes = 0
        self._next_sim_us = self.FLUSH_SIM_US
        self._next_wall = time.monotonic() + self.FLUSH_WALL_S

    def write(self, time_unix_us: int, packet: bytes) -> None:
        self._f.write(self._ts.pack(time_unix_us) + bytes(packet))
        self.records += 1

    def write_many(self, time_unix_us: int, packets) -> None:
        """`write` of each packet, all with the same timestamp, in one buffered write."""
        ts = self._ts.pack(time_unix_us)
        self._f.write(b"".join([ts + p for p in packets]))
        self.records += len(packets)

    def tick(self, t_us: int) -> None:
        """Flush when t_us (the shell's simulation time) crosses a whole simulated second or
        FLUSH_WALL_S of wall time passed since the last flush."""
        if t_us >= self._next_sim_us or time.monotonic() >= self._next_wall:
            self.flush()
            self._next_sim_us = (t_us // self.FLUSH_SIM_US + 1) * self.FLUSH_SIM_US

    def flush(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self.flushes += 1
        self._next_wall = time.monotonic() + self.FLUSH_WALL_S

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


# ---------------------------------------------------------------- UDP


def parse_udp_url(url: str) -> tuple[str, int]:
    """'udp:HOST:PORT' (or 'udpout:', or 'HOST:PORT') -> (host, port); IPv4 literals only."""
    s = url
    for prefix in ("udpout:", "udp:"):
        if s.startswith(prefix):
            s = s[len(prefix) :]
    host, sep, port = s.rpartition(":")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        socket.inet_aton(host)
        p = int(port)
    except (OSError, ValueError):
        raise ValueError(f"ground-station URL {url!r}: want udp:A.B.C.D:PORT") from None
    if not sep or not 0 < p < 65536:
        raise ValueError(f"ground-station URL {url!r}: port out of range")
    return host, p


class PortError(OSError):
    """A port cannot be bound; the message names it (`port 14600 is in use`)."""


def udp_socket(port: int, host: str = "127.0.0.1") -> socket.socket:
    """A non-blocking UDP socket bound to host:port (0 = ephemeral); PortError if it cannot
    be bound."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    try:
        s.bind((host, port))
    except OSError as exc:
        s.close()
        if exc.errno == errno.EADDRINUSE:
            raise PortError(f"port {port} is in use") from None
        raise PortError(f"port {port}: {exc.strerror or exc}") from None
    s.setblocking(False)
    return s


def recv_all(sock: socket.socket, limit: int = 1000) -> list[tuple[bytes, tuple]]:
    """Every datagram waiting on a non-blocking socket (at most `limit`)."""
    out = []
    for _ in range(limit):
        try:
            out.append(sock.recvfrom(65535))
        except (BlockingIOError, InterruptedError):
            break
        except ConnectionRefusedError:  # ICMP from an earlier send to a closed port
            continue
    return out


def set_blocking_timeout(sock: socket.socket, timeout_s: float) -> None:
    """Make `sock` blocking with kernel timeouts (SO_RCVTIMEO / SO_SNDTIMEO): a `recvfrom`
    waits for a datagram itself (one system call instead of select + recvfrom) and raises
    BlockingIOError after `timeout_s`. A signal handler runs during the wait and the call goes
    on waiting (PEP 475), so a stop flag is seen within `timeout_s`."""
    sec = int(timeout_s)
    tv = struct.pack("ll", sec, int((timeout_s - sec) * 1e6))
    sock.setblocking(True)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, tv)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, tv)


def recv_one(sock: socket.socket) -> list[tuple[bytes, tuple]]:
    """The next datagram on a `set_blocking_timeout` socket as a one-item list, [] after the
    timeout (or an ICMP error of an earlier send, or a signal)."""
    try:
        return [sock.recvfrom(65535)]
    except (BlockingIOError, InterruptedError, ConnectionRefusedError):
        return []


def admitted_messages(sock: socket.socket, parser, gate, raw_ids=(), limit: int = 1000):
    """(message, sender) for each message waiting on `sock` (`recv_all` of up to `limit`
    datagrams, parsed by `parser`, a `wire.DatagramParser`) whose sender `gate` admits and
    which it accepts (a `hexftc.link.security` gate: peer, ids, signing, times; it counts what
    it drops). Messages of `raw_ids` come as the parser's raw tuples (`gate.accept_raw`)."""
    return admitted(recv_all(sock, limit), parser, gate, raw_ids)


def admitted(datagrams, parser, gate, raw_ids=()):
    """`admitted_messages` of received (data, sender) pairs."""
    for data, addr in datagrams:
        if not gate.admit(addr):
            continue
        for msg in parser.parse(data, raw_ids):
            if gate.accept_raw(msg) if type(msg) is tuple else gate.accept(msg, addr):
                yield msg, addr


DATAGRAM_BYTES = 1400  # a batch of packets per datagram, about an Ethernet MTU (as PX4 sends)


class Outbox:
    """Packets to a set of UDP peers, gathered into datagrams of up to DATAGRAM_BYTES (whole
    packets: a receiver parses a datagram as a packet stream, as MAVLink over UDP allows). A
    datagram leaves when it is full, at `flush()`, or at `tick(now)` once its first packet has
    waited `max_wait_s` (wall); fewer send calls for the same bytes in the same order."""

    def __init__(self, sock, peers: list, max_wait_s: float, on_error) -> None:
        self.sock, self.peers, self.max_wait_s = sock, peers, float(max_wait_s)
        self._on_error = on_error
        self._buf: list[bytes] = []
        self._bytes = 0
        self._since = 0.0  # wall time of the first packet waiting
        self.datagrams = 0

    def put(self, packets: list[bytes], now: float) -> None:
        if not self.peers:
            return
        for pkt in packets:
            if self._bytes + len(pkt) > DATAGRAM_BYTES and self._buf:
                self._send()
            if not self._buf:
                self._since = now
            self._buf.append(pkt)
            self._bytes += len(pkt)

    def tick(self, now: float) -> None:
        """Send what has waited max_wait_s or longer."""
        if self._buf and now - self._since >= self.max_wait_s:
            self._send()

    def flush(self) -> None:
        if self._buf:
            self._send()

    def _send(self) -> None:
        data = b"".join(self._buf)
        self._buf, self._bytes = [], 0
        self.datagrams += 1
        for addr in self.peers:
            try:
                self.sock.sendto(data, addr)
            except OSError:
                self._on_error()


def free_port_base(n: int = 3, start: int = 20000, stop: int = 60000, seed=None) -> int:
    """A base port N with N..N+n-1 bindable on 127.0.0.1 now (random start, for tests)."""
    import random

    rnd = random.Random(seed)
    for _ in range(200):
        base = rnd.randrange(start, stop - n)
        socks = []
        try:
            for k in range(n):
                socks.append(udp_socket(base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP port range found on 127.0.0.1")


def run_node(node) -> int:
    """Run a shell's `node.run()` with SIGINT/SIGTERM setting `node.stop` (a clean stop that
    still writes logs and stats), `node.close()` always, the old handlers restored. Returns
    run()'s code, 128 + the signal number if a signal stopped it."""
    caught: list[int] = []

    def _stop(signum, frame):  # noqa: ARG001
        caught.append(signum)
        node.stop = True

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = node.run()
    finally:
        node.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 128 + caught[0] if caught and not rc else rc


class _EarlyStop(Exception):
    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def check_writable(*paths) -> None:
    """ValueError (one line) unless each given path (None: skipped) can be written later: its
    directory exists and is writable. Output files written at the end of a run are checked
    before it starts."""
    for path in paths:
        if path is None:
            continue
        d = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(d):
            raise ValueError(f"cannot write {path}: no directory {d}")
        if not os.access(d, os.W_OK | os.X_OK) or os.path.isdir(path):
            raise ValueError(f"cannot write {path}")


def run_shell(prog: str, args, node_cls, writable: tuple, refuse_key) -> int:
    """A shell's `run_cli`: refuse an unusable --signing-key (`refuse_key(path, prog)`), check
    the output paths `writable` can be written, build `node_cls(args)`, run it
    (`run_program`)."""
    if refuse_key(getattr(args, "signing_key", None), prog):
        return 2

    def make():
        check_writable(*writable)
        return node_cls(args)

    return run_program(prog, make)


def run_program(prog: str, make_node) -> int:
    """A shell process's main: build the node with `make_node()` (bad input, e.g. a scenario,
    a setting, a port in use: one line naming it, exit code 2, no traceback), then
    `run_node`. A SIGINT/SIGTERM while building (warm-up) stops at once: 128 + signal."""

    def early(signum, frame):  # noqa: ARG001
        raise _EarlyStop(signum)

    old = {s: signal.signal(s, early) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            node = make_node()
        except _EarlyStop as e:
            name = signal.Signals(e.signum).name
            print(f"{prog}: stopped by {name} before the start", file=sys.stderr)
            return 128 + e.signum
        except (ValueError, OSError) as exc:  # ConfigError, ScenarioError, PortError, ...
            print(f"{prog}: {exc}", file=sys.stderr)
            return 2
        startup.done()  # built and warm: the loop's GcPacer takes over
        return run_node(node)
    finally:
        for s, h in old.items():
            signal.signal(s, h)


PR_SET_TIMERSLACK = 29  # <linux/prctl.h>


def set_timer_slack_ns(ns: int) -> bool:
    """Ask Linux to wake this process's timed waits (select, sleep) within `ns` of their
    deadline rather than the default 50 us (prctl PR_SET_TIMERSLACK). False where prctl is not
    available (not Linux); the waits are then only later, never wrong."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_TIMERSLACK, int(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
