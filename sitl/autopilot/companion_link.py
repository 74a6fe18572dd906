"""The plant's side of the companion link: the sensor datagrams sent, and the books of the
lockstep protocol (which sample each ACTUATOR_OUTPUT_STATUS answers, round trips, resends,
samples never answered)."""

from __future__ import annotations

from hexftc.link import security
from hexftc.link.runstats import RunningStats

KEEP_UNANSWERED = 300  # real time: samples older than this many periods (~1 s) count as lost


class CompanionLink:
    """Sends to the companion (`send`) and takes its answers (`take_answer`)."""

    def __init__(self, sock, addr: tuple[str, int], drop) -> None:
        self.sock, self.addr, self._drop = sock, addr, drop
        self.answer_time_us = -1  # time_usec of the latest ACTUATOR_OUTPUT_STATUS taken
        self.sent_wall: dict[int, float] = {}  # sensor time_us -> wall send time
        self.rtt_s = RunningStats()  # bounded: statistics only, not the samples
        self.resends = 0
        self.unanswered = 0

    def send(self, packets: list[bytes]) -> None:
        try:
            self.sock.sendto(b"".join(packets), self.addr)
        except OSError:
            self._drop("send_companion_error")

    def send_sample(self, t_us: int, packets: list[bytes], now: float) -> None:
        """The sensor datagram of time t_us, sent at wall time `now` (s)."""
        self.sent_wall[t_us] = now
        self.send(packets)

    def take_answer(self, t_us: int, now: float) -> str | None:
        """An ACTUATOR_OUTPUT_STATUS of time_usec t_us arriving at wall time `now`: None when it
        answers a sample sent (taken), else why not ('duplicate', or what
        `security.answer_problem` finds)."""
        why = security.answer_problem(t_us, self.answer_time_us, self.sent_wall)
        if why is not None:
            return why
        self.answer_time_us = t_us
        sent = self.sent_wall.pop(t_us, None)
        if sent is not None:
            self.rtt_s.append(now - sent)
        return None

    def expire(self) -> None:
        """Real time: samples unanswered for about a second are counted as lost."""
        if len(self.sent_wall) > KEEP_UNANSWERED:
            for key in sorted(self.sent_wall)[:-KEEP_UNANSWERED]:
                del self.sent_wall[key]
                self.unanswered += 1

    def close_books(self) -> None:
        """The end of a real-time run: what is still unanswered is lost."""
        self.unanswered += len(self.sent_wall)
        self.sent_wall.clear()
