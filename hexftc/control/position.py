"""Position loop (section 3.1): reference model (6) and linear law (7) with integral state.

Works in specific thrust (thrust per unit mass, m/s^2, ERRATA 3): the output is the commanded
specific thrust vector a_c = t_c / m in NED. Scalar maths on 3-vectors (runs every 3 ms).
"""

from __future__ import annotations

import math

import numpy as np

from hexftc.control.config import PositionConfig
from hexftc.model import jit
from hexftc.model.vehicle import G_M_S2


class PositionLoop:
    """Reference model (6) and control law (7). Inputs/outputs NED, SI units."""

    def __init__(self, config: PositionConfig | None = None) -> None:
        self.cfg = cfg = config or PositionConfig()
        self._kp = tuple(w * w for w in cfg.ref_omega_n_rad_s)
        self._kd = tuple(
            2.0 * z * w for z, w in zip(cfg.ref_zeta, cfg.ref_omega_n_rad_s, strict=True)
        )
        self._ilim = tuple(
            lim / k if k > 0 else 0.0
            for lim, k in zip(cfg.integral_limit_m_s2, cfg.K_i, strict=True)
        )
        self._tan_tilt = math.tan(math.radians(cfg.max_tilt_deg))
        # Compiled path (hexftc/jit.py): the same step in one kernel call, constants in _par.
        self._kernel = _KERNEL if jit.use_jit() else None
        if self._kernel is not None:
            up_max = cfg.max_specific_thrust_m_s2 * math.cos(math.radians(cfg.max_tilt_deg))
            self._par = np.array(
                (*self._kp, *self._kd, *cfg.K_x, *cfg.K_v, *cfg.K_i, *self._ilim,
                 cfg.min_specific_thrust_m_s2, up_max, self._tan_tilt,
                 cfg.max_specific_thrust_m_s2**2),
                dtype=np.float64,
            )  # fmt: skip
        self.reset()

    def reset(self, x0=(0.0, 0.0, 0.0)) -> None:
        self.x_d = list(x0)  # reference position (6)
        self.v_d = [0.0, 0.0, 0.0]
        self.vdot_d = [0.0, 0.0, 0.0]
        self.e_xi = [0.0, 0.0, 0.0]  # integrated position error (7)
        self.a_c = (0.0, 0.0, -G_M_S2)
        self.limited = False

    def step(self, x_c, x, v, dt_s: float) -> tuple[float, float, float]:
        """One period: x_c commanded, x and v estimated position/velocity (NED, m, m/s).

        Returns the specific thrust command a_c = t_c / m (NED, m/s^2) of (7).
        """
        kp, kd, cfg = self._kp, self._kd, self.cfg
        x_d, v_d, vdot_d, e_xi = self.x_d, self.v_d, self.vdot_d, self.e_xi
        if self._kernel is not None:
            r = self._kernel(x_c, x, v, x_d[0], x_d[1], x_d[2], v_d[0], v_d[1], v_d[2],
                             e_xi[0], e_xi[1], e_xi[2], dt_s, self._par)  # fmt: skip
            x_d[:], v_d[:], vdot_d[:], e_xi[:] = r[4:7], r[7:10], r[10:13], r[13:16]
            self.limited = r[3]
            self.a_c = a_c = r[0:3]
            return a_c
        a = [0.0, 0.0, 0.0]
        for i in range(3):
            vdot_d[i] = kp[i] * (x_c[i] - x_d[i]) - kd[i] * v_d[i]  # (6)
            e_x = x_d[i] - x[i]
            e_v = v_d[i] - v[i]
            a[i] = vdot_d[i] + cfg.K_x[i] * e_x + cfg.K_v[i] * e_v + cfg.K_i[i] * e_xi[i]  # (7)
        a[2] -= G_M_S2  # - g, g = (0, 0, g) in NED

        # Limits: vertical first (keep thrust within [min, max]), then tilt, then magnitude.
        limited = [False, False, False]
        up = -a[2]  # upward specific thrust, > 0 in flight
        up_min = cfg.min_specific_thrust_m_s2
        up_max = cfg.max_specific_thrust_m_s2 * math.cos(math.radians(cfg.max_tilt_deg))
        if up < up_min:
            up, limited[2] = up_min, True
        elif up > up_max:
            up, limited[2] = up_max, True
        h = math.hypot(a[0], a[1])
        h_max = min(
            self._tan_tilt * up, math.sqrt(max(cfg.max_specific_thrust_m_s2**2 - up * up, 0.0))
        )
        if h > h_max:
            s = h_max / h
            a[0] *= s
            a[1] *= s
            limited[0] = limited[1] = True
        a[2] = -up
        self.limited = any(limited)

        for i in range(3):
            e_x = x_d[i] - x[i]
            # Conditional integration: stop while limited and the error would push further out.
            if not limited[i] or (e_x * e_xi[i] < 0.0):
                lim = self._ilim[i]
                e_xi[i] = min(lim, max(-lim, e_xi[i] + e_x * dt_s))
            # Integrate the reference model after using it (semi-implicit Euler).
            v_d[i] += vdot_d[i] * dt_s
            x_d[i] += v_d[i] * dt_s
        self.a_c = (a[0], a[1], a[2])
        return self.a_c


def _step_kernel(x_c, x, v, xd0, xd1, xd2, vd0, vd1, vd2, ei0, ei1, ei2, dt_s, par):
    """`PositionLoop.step` as one function for numba: the same expressions in the same order.

    par: K_p (3), K_d (3) of (6); K_x (3), K_v (3), K_i (3) of (7); integral bound (3) on e_xi;
    up_min, up_max, tan(max_tilt), max_specific_thrust^2. Returns the flat tuple (a_c (3),
    limited, x_d (3), v_d (3), vdot_d (3), e_xi (3)) with the states after the step.
    """
    xc0, xc1, xc2 = x_c
    x0, x1, x2 = x
    v0, v1, v2 = v
    # (6) reference model, (7) control law; per axis as in PositionLoop.step.
    vdd0 = par[0] * (xc0 - xd0) - par[3] * vd0
    vdd1 = par[1] * (xc1 - xd1) - par[4] * vd1
    vdd2 = par[2] * (xc2 - xd2) - par[5] * vd2
    ex0, ex1, ex2 = xd0 - x0, xd1 - x1, xd2 - x2
    a0 = vdd0 + par[6] * ex0 + par[9] * (vd0 - v0) + par[12] * ei0
    a1 = vdd1 + par[7] * ex1 + par[10] * (vd1 - v1) + par[13] * ei1
    a2 = vdd2 + par[8] * ex2 + par[11] * (vd2 - v2) + par[14] * ei2
    a2 -= G_M_S2

    # Limits: vertical first, then tilt, then magnitude.
    lim_h = False
    lim_v = False
    up = -a2
    up_min, up_max = par[18], par[19]
    if up < up_min:
        up, lim_v = up_min, True
    elif up > up_max:
        up, lim_v = up_max, True
    h = math.hypot(a0, a1)  # may differ from CPython's math.hypot in the last bit
    h_max = min(par[20] * up, math.sqrt(max(par[21] - up * up, 0.0)))
    if h > h_max:
        s = h_max / h
        a0 *= s
        a1 *= s
        lim_h = True

    # Conditional integration, then the reference model (semi-implicit Euler).
    if not lim_h or (ex0 * ei0 < 0.0):
        ei0 = min(par[15], max(-par[15], ei0 + ex0 * dt_s))
    if not lim_h or (ex1 * ei1 < 0.0):
        ei1 = min(par[16], max(-par[16], ei1 + ex1 * dt_s))
    if not lim_v or (ex2 * ei2 < 0.0):
        ei2 = min(par[17], max(-par[17], ei2 + ex2 * dt_s))
    vd0 += vdd0 * dt_s
    vd1 += vdd1 * dt_s
    vd2 += vdd2 * dt_s
    return (
        a0, a1, -up, lim_h or lim_v,
        xd0 + vd0 * dt_s, xd1 + vd1 * dt_s, xd2 + vd2 * dt_s,
        vd0, vd1, vd2, vdd0, vdd1, vdd2, ei0, ei1, ei2,
    )  # fmt: skip


_KERNEL = jit.njit(_step_kernel)
