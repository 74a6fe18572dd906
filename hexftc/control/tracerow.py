"""The controller's trace row in one kernel call (`Controller.trace_writer`): the values of
`hexftc.outputs.trace.controller_values`, copied from the components' float64 buffers and one
tuple of the controller's own floats into a row of a `TraceRecorder` block, no Python float per
value. The reference stays `controller_values` (tests/test_trace_writers.py: equal bit for bit).

x, the controller's floats (X_* below): x_c (NaN before a command), omega_z_c, gyro, R_IB (row
major), nu_d, step_time_us, then lam_hat (N) at X_LAM and u_bar (N) at X_U, each slot
MAX_ROTORS long (zeros after N): one length of tuple, so one compiled signature for every N.
o, the offsets (O_* below): N, nav x (position then velocity), position loop x_d (then v_d),
attitude loop z_d and omega_d, the shadow estimator's lam, shadow present, nss.
alloc: B_nu_omega (4 x N, row major), u_min (N), u_span (N), then N scratch numbers.
"""

from __future__ import annotations

import math

from hexftc.model import jit
from hexftc.model.airframe import MAX_ROTORS

X_XC, X_OZC, X_GYRO, X_R, X_NU_D, X_STEP_US, X_LAM = 0, 3, 4, 7, 16, 20, 21  # x
X_U = X_LAM + MAX_ROTORS
X_SIZE = X_U + MAX_ROTORS
O_N, O_NAV_X, O_POS_XD, O_ATT_ZD, O_ATT_OMEGA_D, O_SH_LAM, O_SHADOW, O_NSS = range(8)
O_SIZE = 8
_NEUMAIER_SUM = jit.PY_SUM_NEUMAIER  # nu_alloc summed as Problem.nu_achieved_list's sum()


def controller_row(row, t_s, x, started, nav, pos, att, sh, alloc, o):
    """Write the row of controller_layout(N) (keys in hexftc/outputs/trace.py) into `row`:
    buffers nav (NavFilter._F), pos (PositionLoop._b), att (AttitudeLoop._b), sh (the shadow
    estimator's _F, read with o[O_SHADOW]); started: the position loop runs (else its
    reference is NaN). nu_alloc = B Lambda_hat u(u_bar) as Problem.nu_achieved_list sums it."""
    n = o[O_N]
    row[0] = t_s
    k = o[O_NAV_X]
    for i in range(6):  # position, velocity estimate
        row[1 + i] = nav[k + i]
    for i in range(3):
        row[7 + i] = x[X_XC + i]
    k = o[O_POS_XD]
    for i in range(6):  # x_d, v_d
        row[10 + i] = pos[k + i] if started else math.nan
    row[16] = x[X_OZC]
    for i in range(3):
        row[17 + i] = x[X_GYRO + i]
        row[20 + i] = att[o[O_ATT_OMEGA_D] + i]
        row[23 + i] = att[o[O_ATT_ZD] + i]
    r20, r21, r22 = x[X_R + 6], x[X_R + 7], x[X_R + 8]
    s = -r20  # max(-1.0, min(1.0, -R[6])) as Python's min and max pick
    s = s if s < 1.0 else 1.0
    s = s if s > -1.0 else -1.0
    row[26] = math.atan2(r21, r22)
    row[27] = math.asin(s)
    row[28] = math.atan2(x[X_R + 3], x[X_R])
    k = 29  # lam_hat, lam_hat_nss, lam_hat_no_nss
    a, b = (k + n, k + 2 * n) if o[O_NSS] else (k + 2 * n, k + n)
    k_sh = o[O_SH_LAM]
    for i in range(n):
        lam = x[X_LAM + i]
        row[k + i] = lam
        row[a + i] = lam
        row[b + i] = sh[k_sh + i] if o[O_SHADOW] else math.nan
    k += 3 * n
    for i in range(4):
        row[k + i] = x[X_NU_D + i]
    o_min, o_span, o_lu = 4 * n, 5 * n, 6 * n
    for i in range(n):  # Lambda_hat u(u_bar), lam clipped to [0, 1]
        lam = x[X_LAM + i]
        lam = 0.0 if lam <= 0.0 else (1.0 if lam >= 1.0 else lam)
        alloc[o_lu + i] = lam * (alloc[o_min + i] + alloc[o_span + i] * x[X_U + i])
    for r in range(4):
        row[k + 4 + r] = jit.sumprod_at(alloc, r * n, alloc, o_lu, n, _NEUMAIER_SUM)
    k += 8
    for i in range(n):
        row[k + i] = x[X_U + i]
    row[k + n] = x[X_STEP_US]


CONTROLLER_ROW_J = jit.njit(controller_row)  # None without numba
