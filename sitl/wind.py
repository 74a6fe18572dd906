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

One source (hexftc.model.jit): the state lives in one flat buffer (`_D`), the step is scalar
cores (`dryden_step`, `airspeed_core`), and the plant's substep kernel calls them (compiled by
numba, or as they are under CPython) before each substep, so a windy step is one kernel call
like a still-air one. The white noise is drawn by numpy's Generator in blocks, in the same order
as always (5 normals per step), into a noise buffer that the shell tops up between steps
(`Wind.reserve`); the kernel only reads it.
"""

from __future__ import annotations

import math

import numpy as np

from hexftc.model import jit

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


# The wind's buffer: parameters, filter states, noise index and the last output.
_D = jit.layout(
    "WindState",
    mean=3,  # mean wind NED (m/s)
    axes=2,  # the u axis in NED: (cos, sin) of the mean wind's heading (north without one)
    sigma=1,  # turbulence_sigma_m_s (0: the mean wind alone, no noise drawn)
    L=1,  # length_scale_m; 0.0: the MIL-F-8785C low-altitude scales
    min_V=1,  # min_airspeed_m_s
    two=1,  # 2.0, read at run time (airspeed_core)
    x=5,  # unit-variance filter states: u; v (x1, x2); w (x1, x2)
    k=1,  # index of the next normal in the noise buffer
    wind=3,  # wind NED of the last step (m/s)
)


@jit.core
def _second_order_step(b, x1, x2, n1, n2):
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
    d = q22 - l21 * l21
    l22 = math.sqrt(0.0 if 0.0 > d else d)  # max(d, 0.0)
    y1 = e * x1 + l11 * n1
    y2 = e * (b * x1 + x2) + l21 * n1 + l22 * n2
    return y1, y2


@jit.core
def _scales_core(D, altitude_m):
    """(sigma_uv, sigma_w, L_uv, L_w) in m/s and m at altitude_m above ground (m)."""
    s = D[_D.sigma]
    L = D[_D.L]
    if L > 0.0:
        return s, s, L, L
    h_ft = altitude_m / _FT_M
    h_ft = 10.0 if 10.0 > h_ft else h_ft  # clamp to [10, 1000] ft, as min(max(h, 10), 1000)
    h_ft = 1000.0 if 1000.0 < h_ft else h_ft
    f = 0.177 + 0.000823 * h_ft
    return s / f**0.4, s, h_ft / f**1.2 * _FT_M, h_ft * _FT_M


@jit.core
def _output_core(D, altitude_m):
    """The wind NED (m/s): the mean plus the filter outputs scaled by sigma, turned into NED."""
    o = _D.mean
    mn, me, md = D[o], D[o + 1], D[o + 2]
    if D[_D.sigma] == 0.0:
        return mn, me, md
    s_uv, s_w, L_uv, L_w = _scales_core(D, altitude_m)
    o = _D.x
    tu = s_uv * D[o]
    tv = s_uv * _INV_SQRT2 * (_SQRT3 * D[o + 1] + (1.0 - _SQRT3) * D[o + 2])
    tw = s_w * _INV_SQRT2 * (_SQRT3 * D[o + 3] + (1.0 - _SQRT3) * D[o + 4])
    cu, su = D[_D.axes], D[_D.axes + 1]
    return mn + cu * tu - su * tv, me + su * tu + cu * tv, md + tw


@jit.core
def dryden_step(D, N, dt_s, airspeed_m_s, altitude_m):
    """Advance the turbulence by dt_s (s) at airspeed (m/s) and altitude above ground (m).

    Reads 5 normals of N from index D[k] (the caller has reserved them: `Wind.reserve`). Writes
    the states and the output into D and returns the wind NED (m/s), valid over the step.
    """
    o = _D.wind
    if D[_D.sigma] == 0.0:
        return D[o], D[o + 1], D[o + 2]
    min_V = D[_D.min_V]
    V = min_V if min_V > airspeed_m_s else airspeed_m_s  # max(airspeed, min_V)
    s_uv, s_w, L_uv, L_w = _scales_core(D, altitude_m)
    k = int(D[_D.k])
    n0, n1, n2, n3, n4 = N[k], N[k + 1], N[k + 2], N[k + 3], N[k + 4]
    D[_D.k] = k + 5.0
    o = _D.x
    b_uv = dt_s * V / L_uv
    a = math.exp(-b_uv)
    D[o] = a * D[o] + math.sqrt(-math.expm1(-2.0 * b_uv)) * n0  # Gauss-Markov, H_u
    D[o + 1], D[o + 2] = _second_order_step(b_uv, D[o + 1], D[o + 2], n1, n2)  # H_v
    D[o + 3], D[o + 4] = _second_order_step(dt_s * V / L_w, D[o + 3], D[o + 4], n3, n4)  # H_w
    w = _output_core(D, altitude_m)
    o = _D.wind
    D[o], D[o + 1], D[o + 2] = w
    return w


@jit.core
def airspeed_core(D, vn, ve, vd):
    """|v - wind| (m/s) of the velocity v NED (m/s) against the wind of the last step.

    The squares are libm's pow(|x|, 2.0), as CPython's `x ** 2` computes them (it is not always
    x * x: about 1 in 1000 differ in the last bit); the exponent 2.0 is read from D at run
    time so that LLVM cannot fold pow(x, 2.0) into x * x: the same bits on both paths and as
    before the wind became a kernel.
    """
    two = D[_D.two]
    o = _D.wind
    a, b, c = abs(vn - D[o]), abs(ve - D[o + 1]), abs(vd - D[o + 2])
    return math.sqrt(a**two + b**two + c**two)


class Wind:
    """Mean wind plus Dryden turbulence, NED, m/s.

    Inputs: `mean_ned_m_s` constant mean wind (where the air goes, NED, m/s);
    `turbulence_sigma_m_s` intensity (m/s, see module docstring for its meaning per form);
    `length_scale_m` None (MIL-F-8785C low altitude) or a fixed scale (m); `seed` for the
    white noise; `min_airspeed_m_s` floor of V in the filter time constants (hover has V ~ 0).
    `step(dt_s, airspeed_m_s, altitude_m)` advances and returns the wind NED (m/s) as a tuple.
    A `sitl.plant.Plant` steps it inside its kernel (`buffers`, `reserve`).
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
        D = jit.new_buffer(_D, False)
        D[_D.mean : _D.mean + 3] = self.mean_ned_m_s
        D[_D.axes : _D.axes + 2] = (mn / h, me / h) if h > 0.0 else (1.0, 0.0)
        D[_D.sigma] = self.turbulence_sigma_m_s
        D[_D.L] = 0.0 if self.length_scale_m is None else self.length_scale_m
        D[_D.min_V] = self.min_airspeed_m_s
        D[_D.two] = 2.0
        if self.turbulence_sigma_m_s > 0.0:  # the filters start stationary (no spin-up)
            n = self._rng.standard_normal(5).tolist()
            v2, w2 = 0.5 * n[1] + 0.5 * n[2], 0.5 * n[3] + 0.5 * n[4]  # chol [[1, .5], [.5, .5]]
            D[_D.x : _D.x + 5] = (n[0], n[1], v2, n[3], w2)
        D[_D.wind : _D.wind + 3] = _output_core(D, 10.0)
        self._D = D
        self._N = []  # white noise, served from D[k] on

    @property
    def turbulent(self) -> bool:
        """Whether there is turbulence (else the wind is the constant mean and draws nothing)."""
        return self.turbulence_sigma_m_s > 0.0

    def buffers(self, compiled: bool):
        """(D, N): the state and noise buffers, as numpy float64 arrays for a compiled kernel or
        lists for CPython (converted in place: the kernel and `step` share them)."""
        if compiled != (type(self._D) is not list):
            if compiled:
                self._D = np.array(self._D, dtype=np.float64)
                self._N = np.array(self._N, dtype=np.float64)
            else:
                self._D, self._N = self._D.tolist(), self._N.tolist()
        return self._D, self._N

    def reserve(self, n: int):
        """The noise buffer, with at least n normals from the index D[k] on: the unread tail
        followed by new blocks of the generator's stream (the same normals in the same order
        as drawing them one step at a time). Returns N (a new object when it was topped up)."""
        D, N = self._D, self._N
        k = int(D[_D.k])
        left = len(N) - k
        if left >= n:
            return N
        blocks = -(-(n - left) // (5 * _NOISE_BLOCK))
        new = self._rng.standard_normal(5 * _NOISE_BLOCK * blocks)
        if type(D) is list:
            N = N[k:] + new.tolist()
        else:
            N = np.concatenate((N[k:], new))
        self._N = N
        D[_D.k] = 0.0
        return N

    # -- public ------------------------------------------------------------------------------
    @property
    def wind_ned_m_s(self) -> tuple[float, float, float]:
        """Wind of the last step (NED, m/s)."""
        return tuple(jit.read(self._D, _D.wind, 3))

    def step(self, dt_s: float, airspeed_m_s: float, altitude_m: float):
        """Advance the turbulence by dt_s (s) at airspeed (m/s) and altitude above ground (m).

        Returns the wind NED (m/s) valid over the step, as a 3-tuple of floats.
        """
        if self.turbulence_sigma_m_s == 0.0:
            return self.wind_ned_m_s
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"wind.step: dt_s = {dt_s!r} must be finite and > 0")
        if not (math.isfinite(airspeed_m_s) and math.isfinite(altitude_m)):
            raise ValueError(
                f"wind.step: airspeed_m_s = {airspeed_m_s!r}, altitude_m = {altitude_m!r} "
                "must be finite"
            )
        N = self.reserve(5)
        w = dryden_step(self._D, N, float(dt_s), float(airspeed_m_s), float(altitude_m))
        return (float(w[0]), float(w[1]), float(w[2]))
