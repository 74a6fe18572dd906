"""Wind: constant mean wind plus optional Dryden turbulence (MIL-F-8785C), seeded, I/O-free.

Turbulence axes: u along the horizontal mean-wind direction (north if there is no mean wind),
v horizontal to its right, w down. Each component is white noise through the Dryden shaping
filter, evaluated in time along the vehicle's path (frozen field, Taylor's hypothesis, time
constant tau = L / V with V the airspeed, floored at `min_airspeed_m_s`):

    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + tau_u s)                       (first order)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) tau_v s) / (1 + tau_v s)^2  (second order)
    H_w(s) likewise with L_w, sigma_w.

Discretisation is exact for a step with constant V: the filters run on unit-variance states
(x_{k+1} = Phi x_k + chol(P - Phi P Phi^T) n_k, P the stationary covariance), and the output is
scaled by sigma afterwards, so the variance stays exactly sigma^2 even when V, L or sigma change
between steps.

Two parameter forms:
- `length_scale_m=None` (default): MIL-F-8785C low-altitude form. `turbulence_sigma_m_s` is the
  vertical intensity sigma_w (= 0.1 W_20); with h the altitude in ft, clamped to [10, 1000] ft:
  L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2, sigma_u = sigma_v = sigma_w /
  (0.177 + 0.000823 h)^0.4.
- `length_scale_m=L`: isotropic form with sigma_u = sigma_v = sigma_w = `turbulence_sigma_m_s`
  and L_u = L_v = L_w = L (altitude ignored), as the 8785C medium/high-altitude form.
"""

from __future__ import annotations

import math

import numpy as np

_FT_M = 0.3048
_SQRT3 = math.sqrt(3.0)
_INV_SQRT2 = 1.0 / math.sqrt(2.0)
_NOISE_BLOCK = 4096  # steps of white noise drawn at a time (5 normals per step)


def _finite_vec3(name: str, value) -> tuple[float, float, float]:
    try:
        vec = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} must be 3 numbers") from None
    if len(vec) != 3 or not all(math.isfinite(x) for x in vec):
        raise ValueError(f"{name} = {value!r} must be 3 finite numbers")
    return vec


def _positive(name: str, value, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} = {value!r} must be a number")
    value = float(value)
    if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        raise ValueError(f"{name} = {value!r} must be finite and {'>=' if allow_zero else '>'} 0")
    return value


def _second_order_step(b: float, x1: float, x2: float, n1: float, n2: float):
    """One exact step of the unit-variance double-pole filter (x1 Gauss-Markov, x2 its lag).

    b = h / tau. Stationary covariance P = [[1, 1/2], [1/2, 1/2]], Phi = e^-b [[1, 0], [b, 1]].
    """
    e = math.exp(-b)
    q11 = -math.expm1(-2.0 * b)  # 1 - e^-2b, accurate for small b
    e2 = e * e
    q12 = 0.5 * q11 - b * e2
    q22 = q12 - b * b * e2
    l11 = math.sqrt(q11)
    l21 = q12 / l11 if l11 > 0.0 else 0.0
    l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
    y1 = e * x1 + l11 * n1
    y2 = e * (b * x1 + x2) + l21 * n1 + l22 * n2
    return y1, y2


class Wind:
    """Mean wind plus Dryden turbulence, NED, m/s.

    Inputs: `mean_ned_m_s` constant mean wind (where the air goes, NED, m/s);
    `turbulence_sigma_m_s` intensity (m/s, see module docstring for its meaning per form);
    `length_scale_m` None (MIL-F-8785C low altitude) or a fixed scale (m); `seed` for the
    white noise; `min_airspeed_m_s` floor of V in the filter time constants (hover has V ~ 0).
    `step(dt_s, airspeed_m_s, altitude_m)` advances and returns the wind NED (m/s) as a tuple.
    """

    def __init__(
        self,
        mean_ned_m_s=(0.0, 0.0, 0.0),
        turbulence_sigma_m_s: float = 0.0,
        length_scale_m: float | None = None,
        seed: int = 0,
        min_airspeed_m_s: float = 1.0,
    ) -> None:
        self.mean_ned_m_s = _finite_vec3("wind.mean_ned_m_s", mean_ned_m_s)
        self.turbulence_sigma_m_s = _positive(
            "wind.turbulence_sigma_m_s", turbulence_sigma_m_s, allow_zero=True
        )
        self.length_scale_m = (
            None if length_scale_m is None else _positive("wind.length_scale_m", length_scale_m)
        )
        self.min_airspeed_m_s = _positive("wind.min_airspeed_m_s", min_airspeed_m_s)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"wind.seed = {seed!r} must be an integer")
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        mn, me, _ = self.mean_ned_m_s
        h = math.hypot(mn, me)
        self._cu, self._su = (mn / h, me / h) if h > 0.0 else (1.0, 0.0)  # u axis in NED
        self._noise: list[float] = []
        self._k = 0
        # unit-variance filter states: u (first order); v, w (two states each)
        self._xu = self._xv1 = self._xv2 = self._xw1 = self._xw2 = 0.0
        if self.turbulence_sigma_m_s > 0.0:
            self._draw_initial()
        self._wind = self._output(10.0)

    # -- internals ---------------------------------------------------------------------------
    def _normals(self) -> list[float]:
        self._noise = self._rng.standard_normal(5 * _NOISE_BLOCK).tolist()
        self._k = 0
        return self._noise

    def _draw_initial(self) -> None:
        """Start the filters in their stationary distribution (no spin-up transient)."""
        n = self._rng.standard_normal(5).tolist()
        self._xu = n[0]
        self._xv1, self._xv2 = n[1], 0.5 * n[1] + 0.5 * n[2]  # chol of [[1, .5], [.5, .5]]
        self._xw1, self._xw2 = n[3], 0.5 * n[3] + 0.5 * n[4]

    def _scales(self, altitude_m: float):
        """(sigma_uv, sigma_w, L_uv, L_w) in m/s and m."""
        s = self.turbulence_sigma_m_s
        if self.length_scale_m is not None:
            L = self.length_scale_m
            return s, s, L, L
        h_ft = min(max(altitude_m / _FT_M, 10.0), 1000.0)
        f = 0.177 + 0.000823 * h_ft
        return s / f**0.4, s, h_ft / f**1.2 * _FT_M, h_ft * _FT_M

    def _output(self, altitude_m: float) -> tuple[float, float, float]:
        mn, me, md = self.mean_ned_m_s
        if self.turbulence_sigma_m_s == 0.0:
            return (mn, me, md)
        s_uv, s_w, _, _ = self._scales(altitude_m)
        tu = s_uv * self._xu
        tv = s_uv * _INV_SQRT2 * (_SQRT3 * self._xv1 + (1.0 - _SQRT3) * self._xv2)
        tw = s_w * _INV_SQRT2 * (_SQRT3 * self._xw1 + (1.0 - _SQRT3) * self._xw2)
        cu, su = self._cu, self._su
        return (mn + cu * tu - su * tv, me + su * tu + cu * tv, md + tw)

    # -- public ------------------------------------------------------------------------------
    @property
    def wind_ned_m_s(self) -> tuple[float, float, float]:
        """Wind of the last step (NED, m/s)."""
        return self._wind

    def step(self, dt_s: float, airspeed_m_s: float, altitude_m: float):
        """Advance the turbulence by dt_s (s) at airspeed (m/s) and altitude above ground (m).

        Returns the wind NED (m/s) valid over the step, as a 3-tuple of floats.
        """
        if self.turbulence_sigma_m_s == 0.0:
            return self._wind
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"wind.step: dt_s = {dt_s!r} must be finite and > 0")
        if not (math.isfinite(airspeed_m_s) and math.isfinite(altitude_m)):
            raise ValueError(
                f"wind.step: airspeed_m_s = {airspeed_m_s!r}, altitude_m = {altitude_m!r} "
                "must be finite"
            )
        V = max(airspeed_m_s, self.min_airspeed_m_s)
        _, _, L_uv, L_w = self._scales(altitude_m)
        k = self._k
        noise = self._noise if k + 5 <= len(self._noise) else self._normals()
        k = self._k
        n0, n1, n2, n3, n4 = noise[k : k + 5]
        self._k = k + 5
        b_uv = dt_s * V / L_uv
        a = math.exp(-b_uv)
        self._xu = a * self._xu + math.sqrt(-math.expm1(-2.0 * b_uv)) * n0  # Gauss-Markov, H_u
        self._xv1, self._xv2 = _second_order_step(b_uv, self._xv1, self._xv2, n1, n2)  # H_v
        self._xw1, self._xw2 = _second_order_step(dt_s * V / L_w, self._xw1, self._xw2, n3, n4)
        self._wind = self._output(altitude_m)
        return self._wind
