"""Position loop (section 3.1): reference model eq. (6) and linear law eq. (7) with integral state.

Works in specific thrust (thrust per unit mass, m/s^2, errata 3): the output is the commanded
specific thrust vector a_c = t_c / m in NED.

One source (hexftc.model.jit): `_step` and the cores it calls are the loop, compiled by numba
or run as they are under CPython (HEXFTC_JIT=0); constants and state live in one flat buffer
(layout `_L`). The readable numpy version of eqs. (6)-(7) is tests/loop_reference.py.
"""

from __future__ import annotations

import math

from hexftc.control.config import PositionConfig
from hexftc.model import jit
from hexftc.model.vehicle import G_M_S2

# The loop's buffer: constants (set once), then the state of eqs. (6)-(7), per axis (N, E, D).
_L = jit.layout(
    "PositionBuffer",
    K_p=3,  # eq. (6): w_n^2 (1/s^2)
    K_d=3,  # eq. (6): 2 zeta w_n (1/s)
    K_x=3,  # eq. (7) (1/s^2)
    K_v=3,  # eq. (7) (1/s)
    K_i=3,  # eq. (7) (1/s^3)
    e_xi_max=3,  # |e_xi| bound (m s): integral_limit_m_s2 / K_i
    up_min=1,  # upward specific thrust bounds (m/s^2)
    up_max=1,
    tan_tilt=1,  # tan(max_tilt)
    a_max_sq=1,  # max_specific_thrust^2 (m^2/s^4)
    x_d=3,  # reference position (m), eq. (6)
    v_d=3,  # reference velocity (m/s)
    vdot_d=3,  # reference acceleration of the last step (m/s^2)
    e_xi=3,  # integrated position error (m s), eq. (7)
    limited=1,  # 1.0 when the last command was limited
)


@jit.core
def _axis_law(b, i, x_c, x, v):
    """Axis i: v_d_dot of eq. (6) (stored), and the law eq. (7) without -g (m/s^2)."""
    L = _L
    x_d, v_d = b[L.x_d + i], b[L.v_d + i]
    vdot_d = b[L.K_p + i] * (x_c - x_d) - b[L.K_d + i] * v_d  # eq. (6)
    b[L.vdot_d + i] = vdot_d
    e_x, e_v = x_d - x, v_d - v
    return vdot_d + b[L.K_x + i] * e_x + b[L.K_v + i] * e_v + b[L.K_i + i] * b[L.e_xi + i]


@jit.core
def _limit(b, a0, a1, a2):
    """Vertical first (upward thrust within [up_min, up_max]), then the tilt and |a_c|.

    Returns (a0, a1, up, horizontal limited, vertical limited); a_c = (a0, a1, -up).
    """
    L = _L
    up, up_min, up_max = -a2, b[L.up_min], b[L.up_max]
    lim_v = False
    if up < up_min:
        up, lim_v = up_min, True
    elif up > up_max:
        up, lim_v = up_max, True
    # sqrt of the sum of squares, not math.hypot: CPython's and numba's hypot differ in the
    # last bit, this expression is the same IEEE operations on both paths.
    h = math.sqrt(a0 * a0 + a1 * a1)
    h_max = min(b[L.tan_tilt] * up, math.sqrt(max(b[L.a_max_sq] - up * up, 0.0)))
    if h > h_max:
        s = h_max / h
        return a0 * s, a1 * s, up, True, lim_v
    return a0, a1, up, False, lim_v


@jit.core
def _integrate(b, i, x, limited, dt_s):
    """Axis i: conditional integration of e_x (stops while limited, unless the error would
    unwind it), then the reference model eq. (6), semi-implicit Euler."""
    L = _L
    e_x, e_xi = b[L.x_d + i] - x, b[L.e_xi + i]
    if not limited or e_x * e_xi < 0.0:
        m = b[L.e_xi_max + i]
        b[L.e_xi + i] = min(m, max(-m, e_xi + e_x * dt_s))
    v_d = b[L.v_d + i] + b[L.vdot_d + i] * dt_s
    b[L.v_d + i] = v_d
    b[L.x_d + i] += v_d * dt_s


def _step(b, x_c, x, v, dt_s):
    """One period on buffer b: x_c commanded, x, v estimated position, velocity (NED, m, m/s).
    Returns a_c = t_c / m of eq. (7) (NED, m/s^2) and advances the state."""
    a0 = _axis_law(b, 0, x_c[0], x[0], v[0])
    a1 = _axis_law(b, 1, x_c[1], x[1], v[1])
    a2 = _axis_law(b, 2, x_c[2], x[2], v[2]) - G_M_S2  # - g, g = (0, 0, g) in NED
    a0, a1, up, lim_h, lim_v = _limit(b, a0, a1, a2)
    _integrate(b, 0, x[0], lim_h, dt_s)
    _integrate(b, 1, x[1], lim_h, dt_s)
    _integrate(b, 2, x[2], lim_v, dt_s)
    b[_L.limited] = 1.0 if (lim_h or lim_v) else 0.0
    return (a0, a1, -up)


_STEP_COMPILED, _STEP_PURE = jit.kernel(_step)


def _list3(name: str, doc: str):
    """A read-only attribute: buffer field `name` as a new list of 3 floats."""
    off = getattr(_L, name)
    return property(lambda self: jit.read(self._b, off, 3), doc=doc)


class PositionLoop:
    """Reference model eq. (6) and control law eq. (7). Inputs/outputs NED, SI units.

    State (read-only views of the buffer, fresh lists): x_d, v_d, vdot_d, e_xi; limited (bool);
    a_c the last output.
    """

    def __init__(self, config: PositionConfig | None = None) -> None:
        self.cfg = cfg = config or PositionConfig()
        compiled = jit.use_jit()
        self._kernel = _STEP_COMPILED if compiled else None
        self._step = _STEP_COMPILED if compiled else _STEP_PURE
        self._b = b = jit.new_buffer(_L, compiled)
        w, z, tilt = cfg.ref_omega_n_rad_s, cfg.ref_zeta, math.radians(cfg.max_tilt_deg)
        lim = cfg.integral_limit_m_s2
        jit.fill(
            b,
            _L,
            K_p=[w[i] * w[i] for i in range(3)],
            K_d=[2.0 * z[i] * w[i] for i in range(3)],
            K_x=cfg.K_x,
            K_v=cfg.K_v,
            K_i=cfg.K_i,
            e_xi_max=[lim[i] / k if k > 0 else 0.0 for i, k in enumerate(cfg.K_i)],
            up_min=cfg.min_specific_thrust_m_s2,
            up_max=cfg.max_specific_thrust_m_s2 * math.cos(tilt),
            tan_tilt=math.tan(tilt),
            a_max_sq=cfg.max_specific_thrust_m_s2**2,
        )
        self.reset()

    def reset(self, x0=(0.0, 0.0, 0.0)) -> None:
        """Reference at x0 (m), at rest; integrator zeroed."""
        zero = (0.0, 0.0, 0.0)
        jit.fill(self._b, _L, x_d=x0, v_d=zero, vdot_d=zero, e_xi=zero, limited=0.0)
        self.a_c = (0.0, 0.0, -G_M_S2)

    def step(self, x_c, x, v, dt_s: float) -> tuple[float, float, float]:
        """One period: x_c commanded, x and v estimated position/velocity (NED, m, m/s).

        Returns the specific thrust command a_c = t_c / m (NED, m/s^2) of eq. (7).
        """
        self.a_c = a_c = self._step(self._b, x_c, x, v, dt_s)
        return a_c

    def warm_up(self) -> None:
        """Load (or compile) the kernel: one step on a scratch copy of the buffer."""
        b = self._b.copy()
        self._step(b, (0.0, 0.0, -10.0), (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 0.003)

    x_d = _list3("x_d", "reference position (m), eq. (6)")
    v_d = _list3("v_d", "reference velocity (m/s)")
    vdot_d = _list3("vdot_d", "reference acceleration of the last step (m/s^2)")
    e_xi = _list3("e_xi", "integrated position error (m s), eq. (7)")
    limited = property(lambda self: bool(self._b[_L.limited]), doc="last command limited")

    def reference_list(self) -> list:
        """x_d then v_d (m, m/s): 6 floats in one read of the buffer (a trace row)."""
        return jit.read(self._b, _L.x_d, 6)


assert _L.v_d == _L.x_d + 3  # reference_list reads both at once
