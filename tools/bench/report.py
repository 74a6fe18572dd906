"""The bench's results as a terminal table and as the targets table of docs/benchmarks.md."""

from __future__ import annotations

import os

from .controller import COMPONENTS


def _forced_by_kind(k: dict) -> str:
    """'nominal 95 %, rotor at 0 63 %, ...': residual fails forced by (a), per kind."""
    out = []
    for name, d in k["by_kind"].items():
        f = d["implied_min_residual_fail_fraction"]
        if f is not None:
            out.append(f"{name.replace('rotor_at_', 'rotor at ')} {100 * f:.0f} %")
    return ", ".join(out)


def compat_lines(k: dict) -> list[str]:
    """Table lines: can (a) and (b) hold together (tools/alloc_quality.py `compatibility`)."""
    sv, f = k["solver"], k["implied_min_residual_fail_fraction"]
    f = None if f is None else 100 * f
    return [
        f"  (a) and (b) together possible: {'yes' if k['can_meet_both'] else 'no'} (warm demands, "
        f"{k['cases']} of {k['of_cases']}, stride {k['stride']}; {k['seconds']:.1f} s)",
        f"    any allocator meeting (a): r'Wr > 1.25 r_opt on >= {g3(f)} % of unattainable "
        f"cases [b: <= 1 %] ({_forced_by_kind(k)}); best p99 ratio "
        f"{g3(k['best_residual_ratio_p99'])}; worse than pinv on >= "
        f"{100 * k['pinv_forced_fraction']:.1f} % of cases [0]",
        f"    incompatible cases {100 * k['incompatible_fraction']:.1f} % of all; solver: "
        f"duality gap {sv['max_relative_duality_gap']:.1e}, undecided {sv['undecided_cases']}, "
        f"SLSQP disagreement {sv['slsqp']['max_relative_disagreement']:.1e} "
        f"({sv['slsqp']['cases']} cases)",
    ]


def g3(x) -> str:
    """3 significant digits, or null."""
    return "null" if x is None else f"{x:.3g}"


def _g(x) -> str:
    """3 significant digits (the table's default), or null."""
    return "null" if x is None else f"{x:.3g}"


def _hot_spot_lines(rows: list, n: int) -> list[str]:
    return [
        f"  {r['own_us_per_step']:7.1f} us  {r['calls_per_step']:5.1f} calls  {r['function']}"
        for r in rows[:n]
    ]


def _machine_lines(res: dict) -> list[str]:
    return [
        f"machine: {res['machine']}; commit {res['git_commit']}",
        f"load (1, 5, 15 min): {[round(x, 2) for x in res['load_start']]}",
        f"speed probe (attitude step, lower is a faster machine): "
        f"{res['speed_probe_us']:.1f} us at start, {res['speed_probe_end_us']:.1f} us at end",
    ]


def _controller_lines(c: dict) -> list[str]:
    cols = ("total", *COMPONENTS, "other")
    lines = ["controller step [us]  (per-step median over repeats; median / p99 / max)"]
    lines.append(f"  {'phase':<18}" + "".join(f"{k:>12}" for k in cols))
    for ph, d in c["phases"].items():
        for stat in ("median", "p99"):
            lines.append(f"  {ph + ' ' + stat:<18}" + "".join(f"{d[k][stat]:12.1f}" for k in cols))
    lines.append(
        f"  worst phase: median {c['median']:.1f} us ({c['median_phase']}), "
        f"p99 {c['p99']:.1f} us ({c['p99_phase']})   [target 12 / 60]"
    )
    lines.append("hot spots (cProfile, failed transient, own time per step):")
    return lines + _hot_spot_lines(c["hot_spots"], 12)


_ALLOC_COLS = (
    ("J/Jmin p99", "cost_ratio_p99"),
    ("fin p99", "cost_ratio_p99_finite"),
    ("bound%", "cost_boundary_fraction"),
    ("J<=1.05%", "cost_within_5pct_fraction"),
    ("r/ropt p99", "residual_ratio_p99"),
    ("att r p99", "residual_attainable_p99"),
    ("r pass%", "residual_pass_fraction"),
    (">pinv%", "worse_than_pinv_fraction"),
    ("t p50 us", "step_us_median"),
    ("t p99 us", "step_us_p99"),
)


def _alloc_cell(key: str, x) -> str:
    if key.endswith("fraction"):  # as a percentage
        return f"{'null' if x is None else f'{100 * x:.1f}':>11}"
    return f"{_g(x):>11}"


def _allocation_lines(a: dict) -> list[str]:
    lines = [
        f"allocation: cold {a['cases']['cases_cold']} cases, warm {a['cases']['cases_warm']}; "
        f"reference check {a['cases']['reference_check']}"
    ]
    if "compatibility" in a:  # JSON from before the check has none
        lines += compat_lines(a["compatibility"])
    lines.append(f"  {'allocator':<20}{'mode':<5}" + "".join(f"{h:>11}" for h, _ in _ALLOC_COLS))
    for label, e in a["allocators"].items():
        for mode, d in (("warm", e), ("cold", e["cold"])):
            cells = "".join(_alloc_cell(k, d[k]) for _, k in _ALLOC_COLS)
            lines.append(f"  {label:<20}{mode:<5}" + cells)
    return lines


def _sim_lines(s: dict) -> list[str]:
    lines = [
        f"in-process paper scenario ({s['sim_s']} s): {_g(s['default']['realtime_factor'])}x "
        f"(shadow estimator on, as `hexftc sim`), {_g(s['no_shadow']['realtime_factor'])}x "
        f"without   [target 60x]; first use (kernel load) {s['first_use_s']:.2f} s, "
        f"{s['compiled_path']}",
        "  hot spots (cProfile, own time per 3 ms step):",
    ]
    return lines + _hot_spot_lines(s["hot_spots"], 10)


def _link_lines(lk: dict, rt: dict) -> list[str]:
    lines = [
        f"lockstep MAVLink pair: {_g(lk.get('realtime_factor'))}x   [target 25x]"
        + (f"  ({lk['reason']})" if "reason" in lk else "")
    ]
    if rt.get("overrun_fraction") is None:
        lines.append(f"real time: null ({rt.get('reason')})")
    else:
        lines.append(
            f"real time ({rt['sim_s']} s): overruns {100 * rt['overrun_fraction']:.2f} % "
            f"[0], jitter p99 {rt['jitter_p99_ms']:.3f} ms [<=0.25], latency p50 "
            f"{rt['latency_p50_ms']:.3f} / p99 {rt['latency_p99_ms']:.3f} ms [<=0.5]"
        )
    return lines


def _load_lines(res: dict) -> list[str]:
    share = ", ".join(
        f"{k} {v['process']:.2f}"
        + (f"+{v['children']:.2f}" if v["children"] else "")
        + (f" (machine {100 * v['machine_busy']:.0f} %)" if "machine_busy" in v else "")
        for k, v in res.get("cpu_share", {}).items()
    )
    return [
        f"CPU share per wall s (process+children; machine busy): {share}",
        f"load at end: {[round(x, 2) for x in res['load_end']]}; wall {res['wall_s']:.1f} s",
    ]


def table(res: dict) -> str:
    """The terminal table of a results dict: one block per part of the bench."""
    lines = _machine_lines(res)
    lines += _controller_lines(res["controller"])
    if res.get("rotor_count"):
        lines += _rotor_count_lines(res["rotor_count"])
    if res.get("budget"):
        lines += _budget_lines(res["budget"])
    lines += _allocation_lines(res["allocation_detail"])
    lines += _sim_lines(res["sim"])
    lines += _link_lines(res["lockstep"], res["realtime"])
    return "\n".join(lines + _load_lines(res))


def compat_row(k: dict) -> tuple[str, str, str]:
    """Markdown row: the residual-fail fraction (a) forces on any allocator, per kind."""
    f = k["implied_min_residual_fail_fraction"]
    f = None if f is None else 100 * f
    return (
        "(a) with (b), any allocator: unattainable warm cases with r'Wr > 1.25 r_opt forced by "
        "(a); best reachable p99 ratio",
        "<= 1 % (both met)",
        f"{'compatible' if k['can_meet_both'] else 'incompatible'}: >= {g3(f)} % "
        f"({_forced_by_kind(k)}); {g3(k['best_residual_ratio_p99'])}",
    )


def _gu(x, fmt="{:.3g}", unit="") -> str:
    return "null" if x is None else fmt.format(x) + unit


def _pc(x) -> str:
    return "null" if x is None else f"{100 * x:.1f} %"


def _rotor_count_lines(r: dict) -> list[str]:
    lines = ["controller step by rotor count [us] (replays interleaved; median / p99)"]
    for n, d in r["per_n"].items():
        lines.append(f"  N = {n} ({d['airframe']}): {d['median']:.1f} / {d['p99']:.1f}")
    lines.append(
        f"  N = 8 / N = 6: median {r['ratio_median']:.2f}, p99 {r['ratio_p99']:.2f}"
        f"   [target <= {r['target']:g}]"
    )
    return lines


def _rotor_count_rows(r: dict | None) -> list[tuple]:
    if not r:
        return []
    per = {int(k): v for k, v in r["per_n"].items()}  # JSON keys are strings
    d6, d8 = per[6], per[8]
    return [
        (
            "controller step N = 8 (octo_x) / N = 6 (Firefly), median",
            f"<= {r['target']:g}",
            f"{r['ratio_median']:.2f} ({d8['median']:.0f} / {d6['median']:.0f} us)",
        )
    ]


def _budget_lines(b: dict) -> list[str]:
    if not b.get("quotas"):
        return [f"companion on one core: null ({b.get('reason')})"]
    c, p = b["command_us"], b["period_us"]
    lines = [
        f"companion pinned to CPU {b['cpu']} (command / whole period, us): median "
        f"{c['median']:.1f} / {p['median']:.1f}, p99 {c['p99']:.0f} / {p['p99']:.0f}, max "
        f"{c['max']:.0f} / {p['max']:.0f}"
    ]
    for q, d in b["quotas"].items():
        lines.append(
            f"  at {100 * float(q):.0f} % of the core: period p99 {d['period_p99_ms']:.2f} ms, "
            f"max {d['period_max_ms']:.2f} ms, margin {d['margin_p99_ms']:.2f} / "
            f"{d['margin_max_ms']:.2f} ms of 3 ms; latency p99 {d['latency_p99_ms']:.2f} ms"
        )
    return lines


def _budget_rows(b: dict | None) -> list[tuple]:
    if not b or not b.get("quotas"):
        return []
    return [
        (
            f"companion at {100 * float(q):.0f} % of one core ({1 / float(q):.0f}x slower): "
            "period p99 / max; margin of 3 ms",
            "margin > 0",
            f"{d['period_p99_ms']:.2f} / {d['period_max_ms']:.2f} ms; "
            f"{d['margin_p99_ms']:.2f} / {d['margin_max_ms']:.2f} ms",
        )
        for q, d in b["quotas"].items()
        if float(q) < 1.0
    ]


def _controller_rows(c: dict) -> list[tuple]:
    ph = c["phases"]
    comp = ", ".join(
        f"{k} {max(p[k]['median'] for p in ph.values()):.0f}" for k in (*COMPONENTS, "other")
    )
    return [
        ("controller step median (worst phase)", "<= 12 us", f"{c['median']:.1f} us"),
        ("controller step p99 (worst phase)", "<= 60 us", f"{c['p99']:.0f} us"),
        ("  per component, median (worst phase; no fast path)", "", comp + " us"),
    ]


def _allocation_rows(res: dict) -> list[tuple]:
    a = res["allocation"]
    w, nw, pp, p10 = a["wls"], a["newton"], a["paper"], a["paper(i_max=10)"]
    rows = [
        ("wls warm: J (17) <= 1.05 J_min", ">= 99 % of cases", _pc(w["cost_within_5pct_fraction"])),
        ("wls warm: J (17) on the box boundary (J = inf)", "", _pc(w["cost_boundary_fraction"])),
        ("wls warm: r'Wr / lsq_linear optimum p99", "<= 1.25", _gu(w["residual_ratio_p99"])),
        ("wls warm: cases worse than pinv", "0", _pc(w["worse_than_pinv_fraction"])),
        ("newton warm: J <= 1.05 J_min; r'Wr ratio p99", "",
         f"{_pc(nw['cost_within_5pct_fraction'])}; {_gu(nw['residual_ratio_p99'])}"),
        ("paper (i_max 30) warm / cold: J <= 1.05 J_min; r'Wr ratio p99", "",
         f"{_pc(pp['cost_within_5pct_fraction'])} / "
         f"{_pc(pp['cold']['cost_within_5pct_fraction'])}; "
         f"{_gu(pp['residual_ratio_p99'])} / {_gu(pp['cold']['residual_ratio_p99'])}"),
        ("paper 5 x 10 warm / cold: J <= 1.05 J_min", "",
         f"{_pc(p10['cost_within_5pct_fraction'])} / "
         f"{_pc(p10['cold']['cost_within_5pct_fraction'])}"),
        ("paper 5 x 10 warm / cold: r'Wr ratio p99", "",
         f"{_gu(p10['residual_ratio_p99'])} / {_gu(p10['cold']['residual_ratio_p99'])}"),
    ]  # fmt: skip
    if "compatibility" in res.get("allocation_detail", {}):
        rows.append(compat_row(res["allocation_detail"]["compatibility"]))
    rows.append(("wls warm per call, median", "", _gu(w["step_us_median"], "{:.0f}", " us")))
    return rows


def _speed_rows(res: dict) -> list[tuple]:
    rt = res["realtime"]
    return [
        ("in-process paper scenario", ">= 60x", _gu(res["sim_realtime_factor"], unit="x")),
        ("lockstep MAVLink pair, paper scenario", ">= 25x",
         _gu(res["lockstep_realtime_factor"], unit="x")),
        ("real time: overruns", "0", _pc(rt.get("overrun_fraction"))),
        ("real time: period jitter p99", "<= 0.25 ms", _gu(rt.get("jitter_p99_ms"), unit=" ms")),
        ("real time: latency p50 / p99", "p99 <= 0.5 ms",
         f"{_gu(rt.get('latency_p50_ms'))} / {_gu(rt.get('latency_p99_ms'), unit=' ms')}"),
    ]  # fmt: skip


def _size_label(res: dict) -> str:
    """ "full", "--quick" or "--smoke" (results written before `size` existed: from `quick`)."""
    size = res.get("size") or ("quick" if res.get("quick") else "full")
    return size if size == "full" else f"--{size}"


def _markdown_head(res: dict) -> str:
    """The sentence above the targets table: machine, commit, load, speed probe, CPU share."""
    load = [round(x, 1) for x in res["load_start"]]
    head = (
        f"Machine: {res['machine']}. Commit {res['git_commit']}, "
        f"{_size_label(res)} run, load average at start {load}, "
        f"speed probe {res['speed_probe_us']:.1f} / {res['speed_probe_end_us']:.1f} us "
        "(start / end; attitude step, lower = faster machine)"
    )
    cs = res.get("cpu_share", {})
    if "controller" in cs and "sim" in cs:
        head += (
            f", CPU share (process CPU s per wall s) controller {cs['controller']['process']:.2f}, "
            f"sim {cs['sim']['process']:.2f}"
        )
        if "machine_busy" in cs["controller"]:
            head += (
                f"; whole machine busy {100 * cs['controller']['machine_busy']:.0f} % of "
                f"{os.cpu_count()} CPUs during the controller part"
            )
    return head + ".\n\n"


def markdown(res: dict) -> str:
    """The targets table of docs/benchmarks.md (issue 6) from a results dict."""
    rows = _controller_rows(res["controller"]) + _rotor_count_rows(res.get("rotor_count"))
    rows += _budget_rows(res.get("budget")) + _allocation_rows(res) + _speed_rows(res)
    lines = ["| what | target | measured |", "|---|---|---|"]
    lines += [f"| {w} | {t} | {m} |" for w, t, m in rows]
    return _markdown_head(res) + "\n".join(lines) + "\n"
