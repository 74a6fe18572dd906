"""Position loop (section 3.1): reference model (6) and linear law (7) with integral state.

Works in specific thrust (thrust per unit mass, m/s^2, ERRATA 3): the output is the commanded
specific thrust vector a_c = t_c / m in NED. Scalar maths on 3-vectors (runs every 3 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hexftc.vehicle import G_M_S2


@dataclass(frozen=True)
class PositionConfig:
    """Gains per axis (N, E, D). Defaults: Table 1 for K_x, K_v, K_i; reference model ours."""

    K_x: tuple = (0.5, 0.5, 0.5)  # 1/s^2 (7)
    K_v: tuple = (1.5, 1.5, 1.5)  # 1/s   (7)
    K_i: tuple = (0.05, 0.05, 0.1)  # 1/s^3 (7)
    # Reference model (6): K_p = w_n^2, K_d = 2 zeta w_n. Critically damped at 0.8 rad/s
    # (horizontal) and 1.0 rad/s (vertical): a 3 m step peaks near 0.9 m/s and needs < 0.6 m/s^2,
    # well inside what the vehicle has left after a rotor failure.
    ref_omega_n_rad_s: tuple = (0.8, 0.8, 1.0)
    ref_zeta: tuple = (1.0, 1.0, 1.0)
    # Anti-windup: the integral term's authority is limited to this specific force per axis, and
    # integration stops on an axis while the command is being limited (conditional integration).
    integral_limit_m_s2: tuple = (1.5, 1.5, 2.5)
    max_tilt_deg: float = 35.0  # limit on the angle of a_c from the vertical
    max_specific_thrust_m_s2: float = 20.0  # |a_c| limit (set from the vehicle by the controller)
    min_specific_thrust_m_s2: float = 2.0  # keep away from the T = 0 singularity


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
