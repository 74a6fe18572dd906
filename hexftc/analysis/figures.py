"""The paper's figures and a report from a run (trace.npz + summary.json in DIR).

    hexftc figures DIR [--no-html]     writes DIR/figures/*.png, DIR/report.md, DIR/report.html

Figures (`FIGURES`: name -> file, caption, drawing function; the report refers to them by
name): Fig. 3/4 AVCS slices (nominal, rotor 3 failed, the run's lam_hat), Fig. 6 effectiveness
estimates with and without NSS (one run: the controller runs a shadow estimator with the other
NSS setting on the same data), Fig. 7/8 position and velocity, Fig. 9 attitude and yaw rate,
Fig. 10 virtual controls (optimal allocation from the trace vs the pseudo-inverse allocation
recomputed offline on the same nu_d and lam_hat), Fig. 11 normalised rotor commands, and the
north-east ground track. Fault phases come from `lambda_true` changes in the trace (any run, no
scenario file needed): degradation shaded orange, total failure red. A merged pair trace's spans
without controller rows (the plant flying alone: its fallback landing after the companion's
death) are hatched grey, the link failsafe's events drawn as dash-dot lines and named on the
top panel, and the ground track draws the path flown alone in grey.
"""

from __future__ import annotations

import gc
import math
import multiprocessing
import os
import signal
import threading
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from hexftc.analysis import avcs  # noqa: E402
from hexftc.analysis.run import Run, lam_hat_of_interest  # noqa: E402
from hexftc.model.lifetime import die_with_parent  # noqa: E402
from hexftc.model.vehicle import G_M_S2, Vehicle  # noqa: E402

DEGRADED_COLOR = "#f2b35c"
FAILED_COLOR = "#e8645a"
PHASE_ALPHA = 0.28
ALONE_COLOR = "0.6"  # hatching of the spans without controller rows (the plant alone)
LINK_COLOR = "#6a3d9a"  # the link failsafe's events
DPI = 110
C_TRUE, C_EST, C_REF, C_CMD = "#1f4e9c", "#2ca02c", "#ff7f0e", "#7f7f7f"
C_OPT, C_PINV, C_DES = "#1f4e9c", "#d62728", "#444444"
# one colour per rotor, up to MAX_ROTORS (matplotlib's tab10, then two more)
ROTOR_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
                "#e377c2", "#7f7f7f", "#bcbd22", "#17becf", "#393b79", "#8c6d31")  # fmt: skip


# ---------------------------------------------------------------- plot helpers


def _shade(ax, run: Run) -> None:
    for p in run.phases:
        if p.kind != "nominal":
            c = FAILED_COLOR if p.kind == "failed" else DEGRADED_COLOR
            ax.axvspan(p.t0_s, p.t1_s, color=c, alpha=PHASE_ALPHA, lw=0, zorder=0)
    for t0, t1 in run.no_controller:
        ax.axvspan(t0, t1, facecolor="none", edgecolor=ALONE_COLOR, hatch="//", lw=0, zorder=0)
    for e in run.link_events:
        ax.axvline(e["t_s"], color=LINK_COLOR, ls="-.", lw=0.9, zorder=1)


def _link_labels(ax, run: Run) -> None:
    """The link failsafe's events named above the top panel (link loss, landed, rejoined)."""
    for e in run.link_events:
        name = str(e["kind"]).removeprefix("failsafe_").replace("_", " ")
        ax.annotate(name, (e["t_s"], 1.0), xycoords=("data", "axes fraction"), xytext=(2, 2),
                    textcoords="offset points", rotation=90, va="bottom", ha="left",
                    fontsize=7, color=LINK_COLOR, annotation_clip=False)  # fmt: skip


def _lam_axis(ax, run: Run, label: bool = True):
    """lambda of the faulted rotor on a secondary axis (as the paper overlays lambda_3)."""
    ax2 = ax.twinx()
    ax2.plot(run.t, run.tr["lambda_true"][:, run.rotor - 1], color="k", ls=":", lw=1.0)
    ax2.set_ylim(-0.05, 1.15)
    ax2.set_yticks([0, 0.5, 1])
    if label:
        ax2.set_ylabel(f"λ{run.rotor} [-]", color="0.3")
    ax2.tick_params(axis="y", colors="0.3", labelsize=8)
    ax.set_zorder(ax2.get_zorder() + 1)  # data above the overlay
    ax.patch.set_visible(False)
    return ax2


def _phase_handles(run: Run) -> list:
    from matplotlib.patches import Patch

    kinds = {p.kind for p in run.phases}
    h = []
    if "degraded" in kinds:
        h.append(Patch(color=DEGRADED_COLOR, alpha=0.6, label="degradation"))
    if "failed" in kinds:
        h.append(Patch(color=FAILED_COLOR, alpha=0.6, label="total failure"))
    h.append(plt.Line2D([], [], color="k", ls=":", lw=1.0, label=f"λ{run.rotor} true (right axis)"))
    if run.no_controller:
        h.append(Patch(facecolor="none", edgecolor=ALONE_COLOR, hatch="//",
                       label="no controller rows: the plant alone (fallback)"))  # fmt: skip
    if run.link_events:
        h.append(plt.Line2D([], [], color=LINK_COLOR, ls="-.", lw=0.9, label="link failsafe"))
    return h


def _time_figure(run: Run, n_rows: int, title: str, height_in: float | None = None):
    fig, axes = plt.subplots(
        n_rows, 1, sharex=True, figsize=(10, height_in or 1.0 + 2.0 * n_rows), layout="constrained"
    )
    axes = np.atleast_1d(axes)
    fig.suptitle(title, fontsize=12)
    for ax in axes:
        _shade(ax, run)
        ax.grid(True, alpha=0.3)
        ax.margins(x=0)
    _link_labels(axes[0], run)
    axes[-1].set_xlabel("time [s]")
    axes[-1].set_xlim(run.t[0], run.t[-1])
    return fig, axes


def _legend_top(fig, handles) -> None:
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5), fontsize=9)


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _wrap_gaps(y, jump=math.pi):
    """y with NaN inserted where it wraps (so +-180 deg jumps are not drawn as lines)."""
    y = np.array(y, dtype=float)
    y[1:][np.abs(np.diff(y)) > jump] = np.nan
    return y


# ---------------------------------------------------------------- AVCS (Fig. 3 / 4)


def _avcs_cases(run: Run | None) -> list[tuple[str, np.ndarray, str]]:
    """Nominal, one rotor failed (the paper's rotor 3 on the Firefly; the run's most degraded
    rotor, else rotor 1, on other airframes) and the run's lam_hat of interest."""
    n = run.vehicle.n_rotors if run is not None else 6
    rotor = 3 if n == 6 else 1
    if run is not None and n != 6 and getattr(run, "rotor", None):
        rotor = run.rotor
    failed = np.ones(n)
    failed[rotor - 1] = 0.0
    label = "rotor 3 failed (paper)" if n == 6 and rotor == 3 else f"rotor {rotor} failed"
    cases = [("nominal", np.ones(n), "#1f77b4"), (label, failed, "#d62728")]
    if run is not None:
        t_star, lam = lam_hat_of_interest(run)
        cases.append((f"λ̂ at t = {t_star:.1f} s", np.clip(lam, 0, 1), "#2ca02c"))
    return cases


def lam_text(lam) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in lam) + ")"


def plot_avcs_T(vehicle: Vehicle, cases, path: Path, T_N: float | None = None) -> Path:
    """Fig. 3: slice T = m g of the AVCS in (L, M, N), one 3-D panel per case, same limits."""
    T = vehicle.mass_kg * G_M_S2 if T_N is None else T_N
    slices = []
    for name, lam, color in cases:
        try:
            slices.append((name, lam, color, avcs.avcs_slice(vehicle, lam, {"T": T})))
        except avcs.AvcsError:
            slices.append((name, lam, color, None))
    nominal = slices[0][3]
    fig = plt.figure(figsize=(5.0 * len(cases), 6.0))
    fig.subplots_adjust(left=0.0, right=0.97, top=0.78, bottom=0.04, wspace=0.05)
    fig.suptitle(
        f"Fig. 3: attainable virtual controls at T = m g = {T:.2f} N (black dot: L = M = N = 0)",
        fontsize=12,
    )
    lim = np.ones(3)
    if nominal is not None:  # the nominal slice's extent (finite vertices only), else 1 N m
        ext = np.abs(np.asarray(nominal, dtype=float))
        ext = ext[np.all(np.isfinite(ext), axis=1)]
        if len(ext) and np.all(ext.max(axis=0) > 0.0):
            lim = ext.max(axis=0) * 1.08
    for j, (name, lam, color, P) in enumerate(slices):
        ax = fig.add_subplot(1, len(cases), j + 1, projection="3d")
        # autolim=False: the limits are set below; matplotlib's 3-D autoscale also reads the
        # uninitialised padding of faces with fewer vertices (a random "Axis limits" error)
        if nominal is not None and j > 0:
            nom = Poly3DCollection(
                avcs.facets_3d(nominal), facecolor="none", edgecolor="0.6", lw=0.5
            )
            ax.add_collection3d(nom, autolim=False)
        if P is not None:
            faces = Poly3DCollection(
                avcs.facets_3d(P), facecolor=color, alpha=0.35, edgecolor="k", lw=0.6
            )
            ax.add_collection3d(faces, autolim=False)
            n_rng = yaw_range_at_hover(vehicle, lam, T)
            note = "at L = M = 0: N in " + (
                "(empty)" if n_rng is None else f"[{n_rng[0]:+.3f}, {n_rng[1]:+.3f}] N m"
            )
        else:
            note = "slice empty"
        ax.scatter([0], [0], [0], color="k", s=18, depthshade=False)
        ax.set_xlim(-lim[0], lim[0])
        ax.set_ylim(-lim[1], lim[1])
        ax.set_zlim(-lim[2], lim[2])
        ax.set_xlabel("L [N m]")
        ax.set_ylabel("M [N m]")
        ax.set_zlabel("N [N m]", labelpad=6)
        ax.set_box_aspect((1, 1, 0.8))
        ax.view_init(elev=22, azim=-60)
        sub = f"{name}\nλ = {lam_text(lam)}\n{note}"
        sub += "\n(grey outline: nominal)" if j > 0 else "\n"
        ax.set_title(sub, fontsize=9)
    return _save(fig, path)


def yaw_range_at_hover(vehicle: Vehicle, lam, T_N: float) -> tuple[float, float] | None:
    """Attainable yaw moment range [N m] at (T, L, M) = (T_N, 0, 0), by LP; None if none."""
    fixed = {"T": T_N, "L": 0.0, "M": 0.0}
    try:
        hi = avcs.support_lp(vehicle, lam, fixed, [1.0])
        lo = -avcs.support_lp(vehicle, lam, fixed, [-1.0])
    except (avcs.AvcsError, ValueError):
        return None
    return lo, hi


def plot_avcs_LM0(vehicle: Vehicle, cases, path: Path) -> Path:
    """Fig. 4: slice L = M = 0 of the AVCS in (T, N), all cases overlaid."""
    fig, ax = plt.subplots(figsize=(8, 5.2), layout="constrained")
    fig.suptitle("Fig. 4: attainable virtual controls at L = M = 0", fontsize=12)
    styles = (("-", 1.8), ("-", 3.2), ("--", 1.6))  # a coinciding lam_hat stays visible
    for j, (name, lam, color) in enumerate(cases):
        ls, lw = styles[min(j, len(styles) - 1)]
        try:
            P = avcs.avcs_slice(vehicle, lam, {"L": 0.0, "M": 0.0})
        except avcs.AvcsError:
            ax.plot([], [], color=color, label=f"{name}: empty")
            continue
        Q = np.vstack([P, P[:1]])
        ax.fill(P[:, 0], P[:, 1], color=color, alpha=0.15)
        ax.plot(Q[:, 0], Q[:, 1], color=color, ls=ls, lw=lw, label=f"{name}  λ = {lam_text(lam)}")
    mg = vehicle.mass_kg * G_M_S2
    ax.axvline(mg, color="k", ls="--", lw=1.0, label=f"hover T = m g = {mg:.1f} N")
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_xlabel("T [N]")
    ax.set_ylabel("N (yaw moment) [N m]")
    ax.grid(True, alpha=0.3)
    fig.legend(loc="outside lower center", fontsize=8, ncol=2)
    return _save(fig, path)


# ---------------------------------------------------------------- time-series figures


def plot_effectiveness(run: Run, path: Path) -> Path:
    """Fig. 6: lam_hat with and without NSS (same run: active + shadow estimator) vs truth."""
    tr, t = run.tr, run.t
    active = "with NSS" if run.summary.get("nss", True) else "without NSS"
    fig, axes = _time_figure(
        run,
        2,
        "Fig. 6: effectiveness estimates without (a) and with (b) null-space shaping\n"
        f"one run: the controller flew {active}, the other estimator ran as a shadow "
        "on the same data",
        height_in=7.0,
    )
    for ax, key, tag in ((axes[0], "lam_hat_no_nss", "(a) without NSS"),
                         (axes[1], "lam_hat_nss", "(b) with NSS")):  # fmt: skip
        lam = tr.get(key)
        if lam is None or not np.any(np.isfinite(lam)):
            ax.text(0.5, 0.5, "estimator did not run", transform=ax.transAxes, ha="center")
        else:
            for i in range(lam.shape[1]):
                ax.plot(t, lam[:, i], color=ROTOR_COLORS[i], lw=1.0)
        for i in range(tr["lambda_true"].shape[1]):
            ax.plot(t, tr["lambda_true"][:, i], color=ROTOR_COLORS[i], ls="--", lw=1.0)
        ax.set_ylabel(f"{tag}\nλ̂ [-]")
        ax.set_ylim(-0.08, 1.25)
    n = tr["lambda_true"].shape[1]
    h = [plt.Line2D([], [], color=ROTOR_COLORS[i], label=f"λ̂{i + 1}") for i in range(n)]
    h.append(plt.Line2D([], [], color="k", ls="--", label="true λ (dashed)"))
    _legend_top(fig, h + [x for x in _phase_handles(run) if not x.get_label().startswith("λ")])
    return _save(fig, path)


_AXES = ("north", "east", "height (up)")


def _ned_to_plot(a):
    a = np.array(a, dtype=float)
    a[..., 2] *= -1.0  # show height / climb rate, not down
    return a


def plot_position(run: Run, path: Path) -> Path:
    """Fig. 7: position per axis: command x_c, reference x_d, estimate, truth."""
    tr, t = run.tr, run.t
    fig, axes = _time_figure(run, 3, "Fig. 7: position tracking")
    series = (
        ("pos_cmd_ned_m", C_CMD, "--", "command x_c"),
        ("pos_ref_ned_m", C_REF, "-", "reference x_d"),
        ("pos_est_ned_m", C_EST, "-", "estimate (nav filter)"),
        ("pos_true_ned_m", C_TRUE, "-", "truth"),
    )
    for j, ax in enumerate(axes):
        for key, c, ls, _ in series:
            if key in tr:
                ax.plot(t, _ned_to_plot(tr[key])[:, j], color=c, ls=ls, lw=1.0)
        ax.set_ylabel(f"{_AXES[j]} [m]")
        _lam_axis(ax, run)
    h = [plt.Line2D([], [], color=c, ls=ls, label=lab) for _, c, ls, lab in series]
    _legend_top(fig, h + _phase_handles(run))
    return _save(fig, path)


def plot_velocity(run: Run, path: Path) -> Path:
    """Fig. 8: velocity per axis: reference v_d, estimate, truth."""
    tr, t = run.tr, run.t
    fig, axes = _time_figure(run, 3, "Fig. 8: velocity tracking")
    series = (
        ("vel_ref_ned_m_s", C_REF, "reference v_d"),
        ("vel_est_ned_m_s", C_EST, "estimate (nav filter)"),
        ("vel_true_ned_m_s", C_TRUE, "truth"),
    )
    names = ("north", "east", "climb (up)")
    for j, ax in enumerate(axes):
        for key, c, _ in series:
            if key in tr:
                ax.plot(t, _ned_to_plot(tr[key])[:, j], color=c, lw=0.9)
        ax.set_ylabel(f"{names[j]} [m/s]")
        _lam_axis(ax, run)
    h = [plt.Line2D([], [], color=c, label=lab) for _, c, lab in series]
    _legend_top(fig, h + _phase_handles(run))
    return _save(fig, path)


def commanded_roll_pitch(z_des_ned, yaw_rad) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch [rad] of the desired thrust direction z_d (NED) at heading yaw_rad.

    z_d = R(yaw, pitch, roll) e3 gives Rz(yaw)^T z_d = (sin pitch cos roll, -sin roll,
    cos pitch cos roll).
    """
    z = np.asarray(z_des_ned, dtype=float)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    x1 = c * z[:, 0] + s * z[:, 1]
    y1 = -s * z[:, 0] + c * z[:, 1]
    roll = -np.arcsin(np.clip(y1 / np.linalg.norm(z, axis=1), -1, 1))
    pitch = np.arctan2(x1, z[:, 2])
    return roll, pitch


def plot_attitude(run: Run, path: Path) -> Path:
    """Fig. 9: roll, pitch (commanded from z_d, estimate, truth), yaw, yaw rate."""
    tr, t = run.tr, run.t
    fig, axes = _time_figure(
        run, 4, "Fig. 9: attitude tracking (Euler angles for display only)", height_in=9.5
    )
    eul_t = np.degrees(tr["euler_true_rad"])
    eul_e = np.degrees(tr["euler_est_rad"]) if "euler_est_rad" in tr else None
    if "z_des_ned" in tr and eul_e is not None:
        r_c, p_c = commanded_roll_pitch(tr["z_des_ned"], tr["euler_est_rad"][:, 2])
        cmd = (np.degrees(r_c), np.degrees(p_c))
    else:
        cmd = None
    for j, name in enumerate(("roll φ", "pitch θ")):
        ax = axes[j]
        if eul_e is not None:
            ax.plot(t, eul_e[:, j], color=C_EST, lw=0.5, alpha=0.6)
        ax.plot(t, eul_t[:, j], color=C_TRUE, lw=0.9)
        if cmd is not None:
            ax.plot(t, cmd[j], color=C_REF, lw=0.9)
        ax.set_ylabel(f"{name} [deg]")
        _lam_axis(ax, run)
    ax = axes[2]
    if eul_e is not None:
        ax.plot(t, _wrap_gaps(eul_e[:, 2], 180.0), color=C_EST, lw=0.8)
    ax.plot(t, _wrap_gaps(eul_t[:, 2], 180.0), color=C_TRUE, lw=0.9)
    ax.set_ylim(-185, 185)
    ax.set_yticks([-180, -90, 0, 90, 180])
    ax.set_ylabel("yaw ψ [deg]")
    _lam_axis(ax, run)
    ax = axes[3]
    if "gyro_rad_s" in tr:
        ax.plot(t, np.degrees(tr["gyro_rad_s"][:, 2]), color=C_EST, lw=0.5, alpha=0.6)
    ax.plot(t, np.degrees(tr["omega_true_body_rad_s"][:, 2]), color=C_TRUE, lw=0.9)
    if "yaw_rate_cmd_rad_s" in tr:
        ax.plot(t, np.degrees(tr["yaw_rate_cmd_rad_s"]), color=C_REF, lw=1.0)
    ax.set_ylabel("yaw rate r [deg/s]")
    _lam_axis(ax, run)
    h = [
        plt.Line2D([], [], color=C_REF, label="command (from z_d; r_c)"),
        plt.Line2D([], [], color=C_EST, label="estimate / gyro"),
        plt.Line2D([], [], color=C_TRUE, label="truth"),
    ]
    _legend_top(fig, h + _phase_handles(run))
    return _save(fig, path)


def plot_virtual_controls(run: Run, path: Path) -> Path:
    """Fig. 10: nu_d; nu achieved by the run's allocator and by offline pinv, under lam_hat."""
    tr, t = run.tr, run.t
    idx, _, nu_p = run.pinv()
    alloc = run.summary.get("allocator", "optimal") or "optimal"
    fig, axes = _time_figure(
        run, 4, f"Fig. 10: virtual controls under Λ = Λ̂ ({alloc} from the run; pinv offline)"
    )
    labels = ("T [N]", "L [N m]", "M [N m]", "N [N m]")
    for j, ax in enumerate(axes):
        ax.plot(t, tr["nu_d"][:, j], color=C_DES, lw=1.4)
        if "nu_alloc" in tr:
            ax.plot(t, tr["nu_alloc"][:, j], color=C_OPT, lw=0.8)
        ax.plot(t[idx], nu_p[:, j], color=C_PINV, lw=0.8, alpha=0.85)
        ax.set_ylabel(labels[j])
        _lam_axis(ax, run)
    h = [
        plt.Line2D([], [], color=C_DES, lw=1.4, label="desired ν_d"),
        plt.Line2D([], [], color=C_OPT, label=f"achieved, {alloc} allocation"),
        plt.Line2D([], [], color=C_PINV, label="achieved, pseudo-inverse (offline)"),
    ]
    _legend_top(fig, h + _phase_handles(run))
    return _save(fig, path)


def plot_rotor_commands(run: Run, path: Path) -> Path:
    """Fig. 11: u_bar per rotor, the run's allocator vs offline pinv; saturation at 0 and 1."""
    tr, t = run.tr, run.t
    idx, u_p, _ = run.pinv()
    alloc = run.summary.get("allocator", "optimal") or "optimal"
    n = tr["u_bar_cmd"].shape[1]
    fig, axes = _time_figure(
        run, n, f"Fig. 11: normalised rotor commands ū ({alloc} vs pseudo-inverse)",
        1.5 + 10.0 * n / 6,
    )  # fmt: skip
    for i, ax in enumerate(axes):
        ax.axhline(0.0, color="k", lw=0.6)
        ax.axhline(1.0, color="k", lw=0.6)
        ax.plot(t[idx], u_p[:, i], color=C_PINV, lw=0.8, alpha=0.85)
        ax.plot(t, tr["u_bar_cmd"][:, i], color=C_OPT, lw=0.8)
        ax.set_ylim(-0.08, 1.08)
        ax.set_ylabel(f"ū{i + 1} [-]")
        _lam_axis(ax, run, label=False)
    h = [
        plt.Line2D([], [], color=C_OPT, label=f"{alloc} (flown)"),
        plt.Line2D([], [], color=C_PINV, label="pseudo-inverse (offline, same ν_d, λ̂)"),
    ]
    _legend_top(fig, h + _phase_handles(run))
    return _save(fig, path)


def plot_ground_track(run: Run, path: Path) -> Path:
    """North-east ground track (east right, north up) with commands and fault onsets marked."""
    tr = run.tr
    fig, ax = plt.subplots(figsize=(9.5, 7.0), layout="constrained")
    fig.suptitle("Ground track (north-east plane)", fontsize=12)
    p = tr["pos_true_ned_m"]
    if "pos_est_ned_m" in tr:
        pe = tr["pos_est_ned_m"]
        ax.plot(pe[:, 1], pe[:, 0], color=C_EST, lw=0.6, alpha=0.7, label="estimate")
    ax.plot(p[:, 1], p[:, 0], color=C_TRUE, lw=0.9, label="truth")
    for j, (t0, t1) in enumerate(run.no_controller):  # the path the plant flew alone
        m = (run.t >= t0) & (run.t <= t1)
        lab = "truth, the plant alone (fallback)" if j == 0 else None
        ax.plot(p[m, 1], p[m, 0], color=ALONE_COLOR, lw=2.2, ls="--", label=lab, zorder=4)
        end = np.flatnonzero(m & np.all(np.isfinite(p), axis=1))
        if len(end):
            k = end[-1]
            lab = f"the plant's last row, t = {run.t[k]:.1f} s" if j == 0 else None
            ax.scatter([p[k, 1]], [p[k, 0]], marker="v", s=70, color=ALONE_COLOR, zorder=6,
                       label=lab)  # fmt: skip
    if "pos_cmd_ned_m" in tr:
        c = tr["pos_cmd_ned_m"]
        c = c[np.all(np.isfinite(c), axis=1)]
        if len(c):
            cu = np.unique(np.round(c[:, :2], 6), axis=0)
            ax.scatter(cu[:, 1], cu[:, 0], marker="X", s=90, color=C_REF, zorder=5,
                       label="position commands")  # fmt: skip
    lines = []
    for n, e in enumerate(run.events, start=1):
        k = min(int(np.searchsorted(run.t, e.t_s)), len(run.t) - 1)
        col = FAILED_COLOR if e.effectiveness <= 0 else DEGRADED_COLOR
        if e.effectiveness >= 1:
            col = "#55a868"
        ax.scatter([p[k, 1]], [p[k, 0]], s=150, color=col, edgecolor="k", zorder=6)
        ax.text(p[k, 1], p[k, 0], str(n), ha="center", va="center", fontsize=7, zorder=7)
        lines.append(f"{n}: t = {e.t_s:.1f} s, λ{e.rotor} → {e.effectiveness:.2f}")
    if lines:
        ax.text(1.02, 1.0, "fault events\n" + "\n".join(lines), transform=ax.transAxes,
                va="top", ha="left", fontsize=8, family="monospace")  # fmt: skip
    from matplotlib.patches import Patch

    h, _ = ax.get_legend_handles_labels()
    h += [
        Patch(color=DEGRADED_COLOR, label="fault onset (degradation)"),
        Patch(color=FAILED_COLOR, label="fault onset (total failure)"),
        Patch(color="#55a868", label="rotor healthy again"),
    ]
    fig.legend(handles=h, loc="outside lower center", ncol=3, fontsize=8)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


# ---------------------------------------------------------------- the catalogue


def draw_avcs_T(run: Run, path: Path) -> Path:
    return plot_avcs_T(run.vehicle, _avcs_cases(run), path)


def draw_avcs_LM0(run: Run, path: Path) -> Path:
    return plot_avcs_LM0(run.vehicle, _avcs_cases(run), path)


@dataclass(frozen=True)
class Figure:
    """One figure of a run: its file under DIR/figures/, its caption in the report (`{t_star}`:
    the time [s] of the lam_hat drawn in Fig. 3/4) and the function drawing it (run, path)."""

    file: str
    caption: str
    draw: Callable[[Run, Path], Path]


# name -> Figure, in the order of the report. Figures and report refer to a figure by name.
FIGURES: dict[str, Figure] = {
    "avcs_T": Figure(
        "fig03_avcs_T_mg.png",
        "Fig. 3: AVCS slice at T = m g in (L, M, N): nominal, rotor 3 failed, and "
        "this run's λ̂ at t = {t_star:.1f} s.",
        draw_avcs_T,
    ),
    "avcs_LM0": Figure(
        "fig04_avcs_L_M_0.png", "Fig. 4: AVCS slice at L = M = 0 in (T, N).", draw_avcs_LM0
    ),
    "effectiveness": Figure(
        "fig06_effectiveness.png",
        "Fig. 6: effectiveness estimates without and with NSS (one run, shadow "
        "estimator), true values dashed.",
        plot_effectiveness,
    ),
    "position": Figure(
        "fig07_position.png", "Fig. 7: position per axis (height up).", plot_position
    ),
    "velocity": Figure(
        "fig08_velocity.png", "Fig. 8: velocity per axis (climb rate up).", plot_velocity
    ),
    "attitude": Figure("fig09_attitude.png", "Fig. 9: attitude and yaw rate.", plot_attitude),
    "virtual_controls": Figure(
        "fig10_virtual_controls.png",
        "Fig. 10: virtual controls desired vs achieved (flown allocator, offline pinv).",
        plot_virtual_controls,
    ),
    "rotor_commands": Figure(
        "fig11_rotor_commands.png", "Fig. 11: normalised rotor commands.", plot_rotor_commands
    ),
    "ground_track": Figure(
        "ground_track.png", "Ground track with fault onsets.", plot_ground_track
    ),
}


def caption(name: str, run: Run) -> str:
    """The report's caption of figure `name` for this run."""
    t_star, _ = lam_hat_of_interest(run)
    return FIGURES[name].caption.format(t_star=t_star)


# ---------------------------------------------------------------- entry points


_FORKED: tuple | None = None  # (run, fig_dir) that the forked drawing processes inherit


def _draw(name: str, run: Run | None = None, fig_dir: Path | None = None) -> Path:
    if run is None:  # in a forked drawing process
        run, fig_dir = _FORKED
    f = FIGURES[name]
    return f.draw(run, fig_dir / f.file)


def figure_jobs(jobs: int | None = None, n: int = len(FIGURES)) -> int:
    """Processes that draw the figures: `jobs`, default one per CPU this process may use, at
    most n; 1 where fork is not there, in a daemonic process (no children allowed) or beside
    other threads (a fork copies their locks as they are)."""
    if jobs is None:
        try:
            jobs = len(os.sched_getaffinity(0))
        except AttributeError:  # not Linux
            jobs = os.cpu_count() or 1
    jobs = max(1, min(int(jobs), n))
    if jobs > 1 and (
        "fork" not in multiprocessing.get_all_start_methods()
        or multiprocessing.current_process().daemon
        or threading.active_count() > 1
    ):
        return 1
    return jobs


def _worker_setup():
    """A drawing process's set-up: it dies with its parent, however that ends (kill -9
    included), and leaves Ctrl-C to it (the parent stops the workers: `_stop_now`); it was
    forked with SIGINT blocked (make_figures), which it takes back."""
    die = die_with_parent(signal.SIGKILL)

    def setup() -> None:
        if die is not None:
            die()
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # also drops one pending from the fork
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})

    return setup


def _stop_now(pool: ProcessPoolExecutor) -> None:
    """The drawing processes stopped at once: queued figures are not drawn, and the exit does
    not wait for them (shutdown alone lets the workers finish what is queued; Python 3.14 has
    `terminate_workers`, before it the pool's own process table)."""
    terminate = getattr(pool, "terminate_workers", None)
    if terminate is not None:
        terminate()
        return
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.terminate()
    pool.shutdown(cancel_futures=True)  # the pool's thread ends as it sees them gone


def make_figures(run: Run, fig_dir: Path, jobs: int | None = None) -> dict[str, Path]:
    """Draw every figure of FIGURES into fig_dir; returns name -> path, in FIGURES order.

    With more than one job (`figure_jobs`) the figures are drawn by forked processes, each
    from this process's `run` (nothing pickled but the names and paths), the time series first
    (the heavier ones): 4.5 s -> ~2.5 s wall for the paper's on 2 cores, the same files."""
    global _FORKED
    fig_dir.mkdir(parents=True, exist_ok=True)
    names = list(FIGURES)
    jobs = figure_jobs(jobs, len(names))
    if jobs == 1:
        return {name: _draw(name, run, fig_dir) for name in names}
    run.pinv()  # Fig. 10, 11 and the report's: computed once, here, inherited by the workers
    _FORKED = (run, fig_dir)
    ctx = multiprocessing.get_context("fork")
    pool = ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_setup())
    try:
        gc.freeze()  # forked below: the workers' GC leaves this heap's pages shared, not copied
        # Ctrl-C held back while the first submit forks: in a fork's at-fork hooks (logging's)
        # the KeyboardInterrupt is "ignored", and the drawing went on to the end (exit 0)
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            futures = {name: pool.submit(_draw, name) for name in reversed(names)}
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)  # a held Ctrl-C is raised here
            gc.unfreeze()
        drawn = {name: futures[name].result() for name in names}
    except BrokenProcessPool:  # a drawing process died (memory, a signal): draw them here
        pool.shutdown(cancel_futures=True)  # (the others are gone too: no wait)
        return {name: _draw(name, run, fig_dir) for name in names}
    except BaseException:  # an error drawing one, Ctrl-C: no waiting for the rest
        _stop_now(pool)
        raise
    finally:
        _FORKED = None
    pool.shutdown()
    return drawn
