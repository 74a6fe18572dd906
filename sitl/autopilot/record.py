"""What the plant process records: the .tlog of every message both ways, the streamed trace rows
(the plant's state and the command it applied), the events of the flight (summary.json) and the
link statistics written at the end (`plant_stats`)."""

from __future__ import annotations

import time

import numpy as np

from hexftc.link import transport


class PlantRecord:
    """The tlog (`log`), the trace (`row`, `append`) and the events (`event`) of one run."""

    def __init__(self, tlog_path, trace_path, factory) -> None:
        self.tlog = transport.TlogWriter(tlog_path) if tlog_path else None
        self.trace = factory.TraceRecorder(trace_path) if trace_path else None  # streamed
        self._plant_row = factory.plant_row
        # Flat rows (no dict per period) where the factory offers them: `plant_values` and its
        # `plant_layout(n_rotors, gps_error)`, hexftc.outputs.trace's.
        flat = getattr(factory, "plant_values", None), getattr(factory, "plant_layout", None)
        self._values, self._layout_of = flat if None not in flat else (None, None)
        # ... written in place into one float64 row where it offers `plant_writer` (compiled)
        self._writer_of = getattr(factory, "plant_writer", None) if self._values else None
        self._write = None  # (write, the row it fills): built with the first row
        self._u_slice: slice | None = None  # u_bar_applied in a flat row
        self.events: list[dict] = []  # {t_s, source, kind, detail, ...} (summary.json)

    def log(self, packet: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(time.time_ns() // 1000, packet)

    def log_many(self, packets) -> None:
        """`log` of each packet (one timestamp: they leave together)."""
        if self.tlog is not None:
            self.tlog.write_many(time.time_ns() // 1000, packets)

    def event(self, t_us: int, kind: str, source: str, detail: str, extra: dict) -> None:
        self.events.append(
            {"t_s": t_us * 1e-6, "source": source, "kind": kind, "detail": detail, **extra}
        )

    def row(self, plant, sensors, t_s: float, u_bar):
        """The trace row of this instant (the sensors' errors too, if the suite has them): a
        dict, or the factory's flat values (a list, or one float64 row reused for every row:
        `append` copies it; `append` and `set_applied` take any of them)."""
        s = sensors if hasattr(sensors, "gps_error_ned_m") else None
        if self._values is None:
            return self._plant_row(plant, t_s, u_bar, s)
        if self._u_slice is None:  # the first row: the layout of this plant and sensors
            lay = self._layout_of(len(u_bar), s is not None)
            i = lay.keys.index("u_bar_applied")
            self._u_slice = slice(lay.offsets[i], lay.offsets[i + 1])
            self.trace.layout = lay
            if self._writer_of is not None:
                self._write = self._writer_of(plant, s), np.full(lay.width, np.nan)
        if self._write is None:
            return self._values(plant, t_s, u_bar, s)
        write, row = self._write
        write(row, t_s, u_bar)
        return row

    def set_applied(self, row, u_bar) -> None:
        """The command flown up to the row's instant (known after the row was taken)."""
        if type(row) is dict:
            row["u_bar_applied"] = tuple(u_bar)
        else:
            row[self._u_slice] = u_bar

    def append(self, row) -> None:
        if type(row) is dict:
            self.trace.append(row)
        else:
            self.trace.append_values(row)

    def tick(self, t_us: int) -> None:
        """Idle point: one slice of trace streaming, the tlog flushed once per simulated or wall
        second (a kill -9 loses at most the last second of either)."""
        if self.trace is not None:
            self.trace.tick()
        if self.tlog is not None:
            self.tlog.tick(t_us)

    def flush(self) -> None:
        if self.trace is not None:
            self.trace.flush()
        if self.tlog is not None:
            self.tlog.flush()

    def close_tlog(self) -> None:
        if self.tlog is not None:
            self.tlog.close()


def plant_stats(node, wall_s: float) -> dict:
    """The plant's link statistics (--stats; launch folds them into summary.json)."""
    link = node.link
    rec = node.record
    d = {
        "mode": "lockstep" if node.lockstep else "realtime",
        "warm_up_s": node.warm_up_s,
        "exit_reason": node.exit_reason,
        "sim_time_s": node.t_us * 1e-6,
        "wall_time_s": wall_s,
        "cpu_time_s": time.process_time() - node.cpu0,  # this process, the flight proper
        "realtime_factor": node.t_us * 1e-6 / wall_s if wall_s > 0 else None,
        "from_companion": node.stats_c.as_dict(),
        "from_gcs": node.stats_g.as_dict(),
        "bad_packets": node.parser_c.bad + node.parser_g.bad,
        "dropped": dict(node.dropped),
        "security": {
            "companion_link": node.gate_c.as_dict(),
            "gcs_link": node.gate_g.as_dict(),
        },
        "lockstep_resends": link.resends,
        "unanswered_samples": link.unanswered,
        "tlog_records": rec.tlog.records if rec.tlog is not None else 0,
        "tlog_flushes": rec.tlog.flushes if rec.tlog is not None else 0,
        "gcs_datagrams": node.gcs_out.datagrams,
        "gcs_peers": [f"{h}:{p}" for h, p in node.gcs_peers],
        "crashed": bool(node.plant.crashed),
        "contacts": list(getattr(node.plant, "events", ())),  # touchdowns, crash (launch)
        "gc_collections": list(node.gc.collections) if node.gc is not None else None,
        "round_trip_ms": link.rtt_s.summary_ms(),
        "failsafe": node.failsafe.stats(),
        "provenance": node.provenance,  # launch moves it into summary.json's provenance
        # the plant's events and the sensor-fault windows (scenario and ground station)
        "events": [*rec.events, *getattr(node.sensors, "events", ())],
        "mission_protocol": dict(node.mission.counts),
        "ftp": node.ftp.counts,
        "final_state": {
            "armed": node.navigator.armed,
            "mode": node.navigator.mode.name,
            "landed": node.navigator.landed,
            "battery_remaining_pct": node.battery.remaining_pct,
        },
    }
    if not node.lockstep:
        d["sensor_tick_lateness_ms"] = node.tick_late_s.summary_ms()
        d["sensor_ticks_late_over_1ms"] = node.tick_late_s.count_over(1e-3)
    return d
