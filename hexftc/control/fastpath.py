"""The controller's usual period in one kernel call: the IMU vote, the navigation prediction,
the barometer and GPS updates, the position loop eq. (7), the attitude loop eqs. (9)-(12), the
allocation eqs. (15)-(18) and (in `Controller.step`) the estimator step eqs. (19)-(23).

Each of these is a kernel of its own (`hexftc.model.jit`); called one by one from Python, a
period paid ~6 kernel dispatches (argument unboxing) and the Python glue between them, about
twice the kernels' own time. `_fast_step` calls the very same kernels in the same order with
the same arguments, so its numbers are theirs bit for bit; it runs only when nothing in the
period needs Python before the navigation filter (`Controller._fast_ok`: GPS navigation
without a reset offset to slew out, the vote quiet, the loops started; a barometer reading and
a GPS fix, converted to NED and checked in Python, are taken inside). It stops early,
returning a code, where Python must take over: the vote raised flags (`_decide` runs in
Python, then the rest of the period), the prediction refused its input, the fix was anything
but fused or ignored quietly (`BAIL_GPS`: rejected while fixes were fused, fused after a
glitch, a reset, a re-initialisation: Python reports it and goes on from the fix's outcome).

One source: the module's names `_VOTE`, `_PREDICT`, ... are the plain-Python kernels, so
`_fast_step` itself runs in CPython (HEXFTC_JIT=0, or a controller built with jit.ENABLED
off); `FAST_COMPILED` is a copy whose globals name the compiled kernels, compiled whole.
"""

from __future__ import annotations

import types

from hexftc.control import attitude, estimation, imu_vote, navigation, position
from hexftc.control.allocation import wls
from hexftc.model import jit
from hexftc.model.rotation import euler_to_rot as _euler_to_rot

BAIL_PREDICT = -(1 << 30)  # the prediction refused its input (state unchanged)
BAIL_IMU1 = -(1 << 31)  # IMU 1's sample is not finite (nothing ran: Python counts it)
BAIL_GPS = -(1 << 29)  # the fix's outcome needs Python (state after the GPS update)
# out[STAGE]: how far the call got (an exception inside the allocation is the controller's
# fallback, as around `allocate_fast`; anywhere else it propagates)
STAGE, ALLOCATING, ALLOCATED = 7, 1.0, 2.0
BARO = 8  # out[BARO]: the BARO_* bits of the barometer reading taken (0.0: none)
GPS = 9  # out[GPS]: the GPS_* outcome of the fix taken (-1.0: none)
X0 = 10  # out[X0:X0 + 3]: the position estimate before the fix (after the barometer)
ROT = 13  # out[ROT:ROT + 9]: R_IB of the AHRS attitude (as rotation.euler_to_rot)
OUT_SIZE = 22  # out: a_c (3), nu_d (4), stage, baro bits, GPS outcome, x0 (3), R_IB (9)

_VOTE, _PREDICT, _BARO = imu_vote._STEP_PURE, navigation._PREDICT_PURE, navigation._UPDATE_BARO_PURE
_GPS_UPDATE = navigation._UPDATE_GPS_PURE
_FUSED, _STALE, _REJECTED = navigation.GPS_FUSED, navigation.GPS_STALE, navigation.GPS_REJECTED
_POSITION, _ATTITUDE = position._STEP_PURE, attitude._STEP_PURE
_ALLOCATE, _ESTIMATE = wls._ALLOCATE_PURE, estimation._step_kernel
_OX = navigation._F.x  # the state p (3), v (3) in the navigation filter's float buffer
_OU, _ONR = wls._L.u, wls._LI.nr  # the allocator's command u_bar, its rotor count


def _fast_step(out, use_vote, vb, have1, now, dt, x, roll, pitch, yaw, sel1, nF, nI, pb,
               x_c, ab, omega_z_c, mass, alb, alib, lam, u, eF, eI, learn, has_baro,
               z_baro, has_gps, z_gps, gps_us, gps_rejecting):  # fmt: skip
    """One period (module docstring). x = (a0, g0, a1, g1) as the vote's kernel; sel1: fly IMU
    1's sample (else IMU 0's); lam, u: lam_hat and the last command, MAX_ROTORS values each
    (zeros after the vehicle's n); learn: also run the estimator step on (g, a, u); has_baro:
    a barometer reading came (z_baro: NavFilter.update_baro's z, taken after the prediction);
    has_gps: a fix came (z_gps: NavFilter.update_gps's z = (p, v) NED, gps_us its validity
    time, taken after the barometer); gps_rejecting: the controller is reporting a glitch.

    Returns BAIL_IMU1, -flags (> BAIL_PREDICT) when the vote raised flags (nothing after it
    ran), BAIL_PREDICT, BAIL_GPS (out[GPS]: the fix's outcome; nothing after the update ran)
    or (2 r + bad) * 8 + action + 2 with r the allocation's code, bad 1 when a motor command
    is not in [0, 1] and action the estimator's (-2: not run; `decode`). out: a_c, nu_d,
    stage, baro bits, GPS outcome, x0, R_IB."""
    R = _euler_to_rot(roll, pitch, yaw)  # R_IB, as the controller's
    for i in range(9):
        out[ROT + i] = R[i]
    out[STAGE] = 0.0
    if have1:  # untrusted: as Controller._vote (x - x is 0.0 for finite x)
        a1, g1 = x[2], x[3]
        if ((a1[0] + a1[1] + a1[2]) + (g1[0] + g1[1] + g1[2])) * 0.0 != 0.0:
            return BAIL_IMU1
    if use_vote:
        flags = _VOTE(vb, have1, now, dt, x, roll, pitch, yaw)
        if flags != 0:
            return -flags
    a = x[2] if sel1 else x[0]
    g = x[3] if sel1 else x[1]
    if _PREDICT(nF, nI, a[0], a[1], a[2], R, dt):
        return BAIL_PREDICT
    out[BARO] = 0.0
    if has_baro:
        out[BARO] = float(_BARO(nF, nI, z_baro, now, now))
    o = _OX
    out[GPS] = -1.0
    if has_gps:  # as Controller._gps: the fix; Python takes over unless nothing is to report
        out[X0], out[X0 + 1], out[X0 + 2] = nF[o], nF[o + 1], nF[o + 2]
        r_gps = _GPS_UPDATE(nF, nI, z_gps, gps_us, now)
        out[GPS] = float(r_gps)
        quiet = r_gps == _STALE or (r_gps == _REJECTED if gps_rejecting else r_gps == _FUSED)
        if not quiet:
            return BAIL_GPS
    xe = (nF[o], nF[o + 1], nF[o + 2])
    ve = (nF[o + 3], nF[o + 4], nF[o + 5])
    a_c = _POSITION(pb, x_c, xe, ve, dt)  # eqs. (6)-(7)
    tau, M_d = _ATTITUDE(ab, a_c, R, g, omega_z_c, dt)  # eqs. (9)-(12)
    T = mass * tau
    out[0], out[1], out[2] = a_c[0], a_c[1], a_c[2]
    out[3], out[4], out[5], out[6] = T, M_d[0], M_d[1], M_d[2]
    out[STAGE] = ALLOCATING
    r = _ALLOCATE(alb, alib, T, M_d[0], M_d[1], M_d[2],
                  lam[0], lam[1], lam[2], lam[3], lam[4], lam[5],
                  lam[6], lam[7], lam[8], lam[9], lam[10], lam[11],
                  u[0], u[1], u[2], u[3], u[4], u[5],
                  u[6], u[7], u[8], u[9], u[10], u[11])  # fmt: skip
    out[STAGE] = ALLOCATED
    bad = 0  # a motor command NaN or outside [0, 1]: the controller's fallback
    for i in range(alib[_ONR]):
        ui = alb[_OU + i]
        if not (ui >= 0.0 and ui <= 1.0):
            bad = 1
    action = -2  # not run
    if learn:  # eqs. (19)-(23) on this sample with the command the rotors followed (u)
        action = _ESTIMATE(eF, eI, g[0], g[1], g[2], a[2], u[0], u[1], u[2], u[3], u[4], u[5],
                           u[6], u[7], u[8], u[9], u[10], u[11])  # fmt: skip
    return (r * 2 + bad) * 8 + action + 2


FAST_PURE = _fast_step


def decode(ret: int) -> tuple[int, int, int]:
    """(allocation code r, bad, estimator action or -2) of a completed `_fast_step` (ret >= 0;
    the controller inlines it)."""
    return ret >> 4, (ret >> 3) & 1, (ret & 7) - 2


def _compiled_twin():
    """`_fast_step` with the compiled kernels as its globals, compiled (None without numba)."""
    compiled = {
        "_VOTE": imu_vote._STEP_COMPILED,
        "_PREDICT": navigation._PREDICT_COMPILED,
        "_BARO": navigation._UPDATE_BARO_COMPILED,
        "_GPS_UPDATE": navigation._UPDATE_GPS_COMPILED,
        "_POSITION": position._STEP_COMPILED,
        "_ATTITUDE": attitude._STEP_COMPILED,
        "_ALLOCATE": wls._ALLOCATE_COMPILED,
        "_ESTIMATE": estimation._STEP_KERNEL,
    }
    if any(k is None for k in compiled.values()):
        return None
    g = dict(globals())
    g.update(compiled)
    fn = _fast_step
    twin = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)
    twin.__qualname__, twin.__doc__ = fn.__qualname__, fn.__doc__
    return jit.njit(twin)


FAST_COMPILED = _compiled_twin()
