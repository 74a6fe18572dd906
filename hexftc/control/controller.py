"""The 3 ms controller step: navigation -> position loop -> attitude loop -> allocation, with the
effectiveness estimator closing the adaptive loop (Fig. 2 of the paper).

I/O-free: fed with sensor samples (`hexftc.model.sensing`), returns normalised motor commands. The
same object runs in the in-process simulator, in the companion process and in the benchmarks.
It only ever sees measurements (IMU, AHRS attitude, barometer, GPS), never the plant's true
state, and it never learns of a fault except through its own estimator (but for the campaigns'
baselines, `ControllerConfig.estimator_mode`: "oracle" is told the truth, "nominal" holds
lam_hat at 1).

Sensor loss (docs/navigation.md, "Sensor faults"): `nav_mode` is "wait" (no fix yet, level
hover, < gps_timeout_s from the start), "gps", "dead_reckoning" (no fused fix for gps_timeout_s:
position control on the IMU-propagated estimate, altitude on the barometer), "no_position" (no
fix ever: level attitude, altitude on the barometer), "land" (no fix for land_after_s: descend
at land_speed_m_s) or "landed" (motors off). Every change is an event in `events` (dicts
t_s, source "companion", kind, detail, severity) that the companion sends as STATUSTEXT.

Two IMUs (docs/failsafes.md, "IMU voting"): `step(imu, att, gps, imu1)` takes IMU 1's sample
too; `vote` (`hexftc.control.imu_vote.ImuVote`) says which one is flown (IMU 0 while healthy:
its sample is used as it is, so a healthy flight is the one-IMU flight bit for bit) and, with
both failed or a disagreement it cannot attribute, lands ("land" as above, latched).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from hexftc.control import attitude as _attitude
from hexftc.control import fastpath, tracerow
from hexftc.control import navigation as _navigation
from hexftc.control import position as _position
from hexftc.control.allocation import make_allocator
from hexftc.control.allocation.common import Problem
from hexftc.control.allocation.wls import WlsAllocator
from hexftc.control.attitude import AttitudeLoop
from hexftc.control.config import (  # noqa: F401 (re-exported)
    DEFAULT_ALLOCATOR,
    ESTIMATOR_MODES,
    ControllerConfig,
    ControllerConfigError,
    check_rotor_count,
    controller_config,
)
from hexftc.control.estimation import EffectivenessEstimator
from hexftc.control.imu_vote import ImuVote
from hexftc.control.navigation import (
    BARO_FUSED,
    BARO_REINITIALISED,
    BARO_REJECTED,
    GPS_FUSED,
    GPS_REINITIALISED,
    GPS_REJECTED,
    GPS_RESET,
    NavFilter,
)
from hexftc.control.position import PositionLoop
from hexftc.model import jit
from hexftc.model.airframe import MAX_ROTORS
from hexftc.model.rotation import euler_to_rot
from hexftc.model.sensing import AttitudeSample, GpsSample, ImuSample
from hexftc.model.vehicle import G_M_S2, Vehicle

_NO_FIX = (0.0,) * 6  # the fast path's z_gps without a fix
_ROT, _X0 = fastpath.ROT, fastpath.X0
# x >= 0 and x <= 1 as bound methods, so the motor check runs in C (all(map(...))); NaN fails
_GE0, _LE1 = (0.0).__le__, (1.0).__ge__


class Controller:
    """Adaptive fault-tolerant position controller (the companion computer's job).

    `step(imu, att, gps)` once per control period returns u_bar (N,) in [0, 1], always finite
    (N = vehicle.n_rotors; the loops are the same for every airframe, the allocation and the
    estimator are sized by N).
    """

    def __init__(
        self,
        vehicle: Vehicle | None = None,
        config: ControllerConfig | dict | None = None,
        home_lla: tuple = (48.0, 11.0, 500.0),
    ) -> None:
        self.vehicle = v = vehicle or Vehicle()
        self.n_rotors = v.n_rotors
        if config is None or isinstance(config, dict):
            config = ControllerConfig.from_overrides(config)
        check_rotor_count(config, v.n_rotors)
        self.cfg = cfg = config
        # Thrust limits from the vehicle: the loops never ask for more than ~90 % of full thrust.
        tau_max = 0.9 * float(v.B_nu_omega[0] @ v.u_max) / v.mass_kg
        self.position = PositionLoop(
            dataclasses.replace(cfg.position, max_specific_thrust_m_s2=tau_max)
        )
        self.attitude = AttitudeLoop(
            v.J, dataclasses.replace(cfg.attitude, tau_max_m_s2=tau_max), mass_kg=v.mass_kg
        )
        self.allocator = make_allocator(cfg.allocator, v, **cfg.allocator_options)
        self.estimator = EffectivenessEstimator(v, dt_s=cfg.dt_s, nss=cfg.nss, config=cfg.estimator)
        self.shadow = (
            EffectivenessEstimator(v, dt_s=cfg.dt_s, nss=not cfg.nss, config=cfg.estimator)
            if cfg.shadow_estimator
            else None
        )
        self.nav = NavFilter(cfg.navigation, home_lla=home_lla)
        self.vote = None  # ImuVote, built by reset() when cfg.imu_vote.enabled
        self.home_lla = tuple(home_lla)
        self._mass = v.mass_kg
        self.events: list[dict] = []  # notable changes (GPS lost, landing, ...), oldest first
        sl = cfg.sensor_loss
        self._gps_timeout_us = round(cfg.navigation.gps_timeout_s * 1e6)
        self._baro_timeout_us = round(sl.baro_timeout_s * 1e6)
        self._land_after_us = round(sl.land_after_s * 1e6)
        self._landed_after_us = round(sl.landed_after_s * 1e6)
        # The usual period in one kernel call (`fastpath`): with the WLS allocator's kernel,
        # compiled when the components are (built above with the same `jit.use_jit()`).
        self._fast = None
        self._fast_entry = None  # (kernel, its compiled entry point: `_fast_entry_point`)
        if isinstance(self.allocator, WlsAllocator):
            compiled = jit.use_jit()
            self._fast = fastpath.FAST_COMPILED if compiled else fastpath.FAST_PURE
            self._fast_out = jit.new_buffer(
                jit.layout("FastOut", out=fastpath.OUT_SIZE), compiled and self._fast is not None
            )
        self._pad = (0.0,) * (MAX_ROTORS - v.n_rotors)
        self._adaptive = cfg.estimator_mode == "adaptive"
        self.reset()

    def reset(self) -> None:
        v = self.vehicle
        n = self.n_rotors
        self._u = [float(v.u_bar_hover)] * n  # last command (what the rotors now follow)
        self._lam = [1.0] * n
        self.x_c = None  # commanded position, NED m (None: hold the first estimate)
        self.omega_z_c = 0.0
        self.nu_d = (v.hover_thrust_N, 0.0, 0.0, 0.0)
        self.a_c = (0.0, 0.0, -G_M_S2)
        self.R_IB = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        self.gyro = (0.0, 0.0, 0.0)
        self._last_time_us = None
        self.steps = 0
        self.rejected_inputs = 0
        self.fallbacks = 0
        self.step_time_us = 0.0  # command + learn, us (shadow estimator excluded)
        self.command_time_us = 0.0  # sensors -> u_bar part, us
        self.learn_time_us = 0.0  # estimator update, us
        self._pending = None  # (gyro, accel, u_prev) of the sample `learn` has not seen yet
        self._pos_started = False
        self._held = False  # `hold` since the last `command`
        # Sensor loss (see the module docstring); times are sample times, int us.
        self.nav_mode = "wait"
        self._t0_us = None
        self._offset = [0.0, 0.0, 0.0]  # a position reset still to slew out of the loop's input
        self._hold_d = None  # altitude held without a fix (estimate, NED down, m)
        self._land_t0_us = None  # start of the descent, its start altitude and the held place
        self._land_d0 = self._land_ne = None
        self._landed_since_us = None
        self._last_baro_us = None
        self._baro_lost = False
        self._baro_rejecting = False
        self._gps_rejecting = False
        self._no_fix_reported = False
        self.vote = ImuVote(self.cfg.imu_vote) if self.cfg.imu_vote.enabled else None
        self._vote_events = 0  # the vote's events already moved into `events`
        self._imu_land = False  # the vote's failsafe: land (latched)
        self._nav_reset = False  # a navigation reset asked for by an IMU switch, not yet done
        self._measured = True  # the sample flown is an IMU's (not the vote's synthetic one)
        self._raw_fix = None  # no live IMU: (d, v_d) of the last GPS fix (the land detector)
        self._local = None

    # -- inputs ------------------------------------------------------------------------------
    def set_position_command(self, position_ned_m, yaw_rate_rad_s: float = 0.0) -> None:
        """Pilot command: position x_c (NED, m) and yaw rate (rad/s). Non-finite is refused."""
        x = tuple(float(c) for c in position_ned_m)
        if len(x) != 3 or not all(math.isfinite(c) for c in x) or not math.isfinite(yaw_rate_rad_s):
            raise ValueError(
                f"position command {position_ned_m!r}, {yaw_rate_rad_s!r} is not finite"
            )
        self.x_c = x
        self.omega_z_c = float(yaw_rate_rad_s)

    def set_effectiveness_oracle(self, lam) -> None:
        """Oracle mode only: the true effectiveness (N numbers in [0, 1]) is lam_hat from the
        next `command` on (the in-process loop calls it at each fault, before the step)."""
        if self.cfg.estimator_mode != "oracle":
            raise ValueError(f"set_effectiveness_oracle in {self.cfg.estimator_mode!r} mode")
        lam = [float(x) for x in lam]
        n = self.n_rotors
        if len(lam) != n or not all(0.0 <= x <= 1.0 for x in lam):
            raise ValueError(f"oracle effectiveness {lam!r} must be {n} numbers in [0, 1]")
        self._lam = lam

    # -- the 3 ms step -------------------------------------------------------------------------
    def _step_dt(self, time_us: int) -> float:
        """The period ending at sample time `time_us`: measured from the last sample when it is
        plausible (0 < dt < 10 dt_s), else the nominal dt_s (first sample, a gap, a reset)."""
        dt, last = self.cfg.dt_s, self._last_time_us
        self._last_time_us = time_us
        if last is not None:
            measured = (time_us - last) * 1e-6
            if 0.0 < measured < 10.0 * dt:
                return measured
        return dt

    def step(
        self,
        imu: ImuSample,
        att: AttitudeSample,
        gps: GpsSample | None = None,
        imu1: ImuSample | None = None,
    ) -> np.ndarray:
        """One period: `command` then `learn`. Returns u_bar (N,) in [0, 1]."""
        if self._pending is not None:
            self.learn()
        u = self._command(imu, att, gps, imu1, True)
        if self._pending is not None:  # not learnt inside the fast path
            self.learn()
        return np.array(u)

    def command(
        self,
        imu: ImuSample,
        att: AttitudeSample,
        gps: GpsSample | None = None,
        imu1: ImuSample | None = None,
    ) -> list:
        """The part of the period between the sensors and the motors: navigation, eqs. (6)-(12) and
        the allocation eqs. (15)-(18) with the lam_hat learnt so far. Returns u_bar as N floats.
        `imu` is IMU 0 (its time is the step's), `imu1` IMU 1's sample of the same time (None:
        none came); the vote chooses which one is flown.

        The estimator update, eqs. (19)-(23), on this sample is left to `learn` (called here first
        if the caller skipped it), so a MAVLink node can send the command before learning:
        lam_hat then reaches the allocation one period (3 ms) later, against lam_hat's ~1 s
        settling time.
        """
        if self._pending is not None:
            self.learn()
        return self._command(imu, att, gps, imu1, False)

    def _command(self, imu, att, gps, imu1, learn: bool) -> list:
        """`command`; with learn, the fast path (`_fast_command`) also runs `learn` inside."""
        self._held = False
        t0 = time.perf_counter()
        dt = self._step_dt(imu.time_us)

        accel, gyro = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
        roll, pitch, yaw = att.roll_rad, att.pitch_rad, att.yaw_rad
        # Untrusted input: on a non-finite value keep the last command rather than feed NaN to
        # any filter (x - x is 0.0 for finite x, NaN for NaN and inf; the sums as sum() adds
        # up three floats, without its call).
        a0, a1, a2 = accel
        g0, g1, g2 = gyro
        if ((a0 + a1 + a2) + (g0 + g1 + g2) + roll + pitch + yaw) * 0.0 != 0.0:
            self.rejected_inputs += 1
            return list(self._u)
        flags = None  # the vote's kernel flags when the fast path ran it and stopped there
        if self._fast is not None and self._fast_ok(imu):
            z = None  # a fix as the navigation filter takes it (None: it would refuse it)
            if gps is not None:
                try:
                    z = self.nav.gps_z(gps, imu.time_us)
                except ValueError:
                    pass  # the component path counts it
            if gps is None or z is not None:
                u = self._fast_command(imu, imu1, att, dt, learn, t0, gps, z)
                if type(u) is list:
                    return u
                flags = u
        R_IB = euler_to_rot(roll, pitch, yaw)
        if self.vote is not None:  # the IMU to fly (IMU 0's own tuples while it is healthy)
            accel, gyro = self._vote(imu, imu1, R_IB, att, dt, flags)
            self._measured = self.vote.selected >= 0
            if not self._measured:  # no live IMU: the specific force of the thrust commanded
                if self.nav_mode != "landed":  # (landed: at rest, the vote's R_IB^T (0, 0, -g))
                    accel = (0.0, 0.0, -float(self.nu_alloc[0]) / self._mass)
        self.R_IB, self.gyro = R_IB, gyro

        # Navigation filter: predict with the IMU, correct with the barometer and GPS.
        now = imu.time_us
        if self._t0_us is None:
            self._t0_us = now
        nav = self.nav
        nav.predict(accel, R_IB, dt)
        if imu.baro is not None or self._last_baro_us is not None:
            self._baro(imu.baro, now)
        jump = None
        if gps is not None:
            jump = self._gps(gps, now)
            if not self._measured:  # no live IMU: the land detector reads GPS itself
                self._raw_fix = (self._frame().to_ned(gps.lat_deg, gps.lon_deg, gps.alt_m)[2],
                                 gps.vel_ned_m_s[2])  # fmt: skip
        return self._after_nav(now, dt, R_IB, gyro, accel, jump, t0)

    def _after_nav(self, now: int, dt: float, R_IB, gyro, accel, jump, t0: float) -> list:
        """The period after the navigation filter (`command`): the mode, the loops, the
        allocation; jump: the estimate's jump to slew out (`_gps`). Returns u_bar (N floats)."""
        self._mode(now, jump)
        if self.nav_mode == "landed":  # on the ground: motors off
            self.a_c = (0.0, 0.0, -G_M_S2)
            self.steps += 1
            self._pending = (gyro, accel, self._u) if self._measured else None
            self._u = [0.0] * self.n_rotors
            self.command_time_us = (time.perf_counter() - t0) * 1e6
            self.step_time_us = self.command_time_us
            return list(self._u)

        # Position loop eqs. (6)-(7) -> specific thrust command.
        if self._pos_started or self.nav_mode in ("no_position", "land"):
            a_c = self.position.step(*self._loop_inputs(now, dt), dt)
        else:
            a_c = (0.0, 0.0, -G_M_S2)  # no position yet: level hover
        self.a_c = a_c

        # Attitude loop eqs. (9)-(12) -> nu_d.
        tau, M_d = self.attitude.step(a_c, R_IB, gyro, self.omega_z_c, dt)
        nu_d = (self._mass * tau, M_d[0], M_d[1], M_d[2])
        self.nu_d = nu_d

        # Allocation eqs. (15)-(18) with lam_hat (learnt up to the last sample), warm-started from
        # the last command. nu_d is finite here: every input was checked and every state is
        # bounded (a non-finite nu_d would still give an in-box command; the range check below
        # is the last guard).
        u_prev = self._u
        try:
            u = self.allocator.allocate_fast(nu_d, self._lam, u_prev)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            u = None
        # Never a NaN or out-of-range value on a motor: hold the last good command instead.
        if u is None or not (all(map(_GE0, u)) and all(map(_LE1, u))):
            self.fallbacks += 1
            u = u_prev
        self._u = u
        self.steps += 1
        # eqs. (19)-(23) on this sample, with the command the rotors were following (u_prev);
        # not on the vote's synthetic sample (no live IMU: nothing measured to learn from).
        self._pending = (gyro, accel, u_prev) if self._measured else None
        self.command_time_us = (time.perf_counter() - t0) * 1e6
        self.step_time_us = self.command_time_us
        return list(u)

    # -- the usual period in one kernel call ---------------------------------------------------
    def _fast_ok(self, imu) -> bool:
        """Nothing in this period needs Python before its GPS fix (`fastpath`; a fix is the
        kernel's to take, or to hand back to Python): GPS navigation within its timeout and no
        reset offset to slew out, the barometer not timing out nor coming back (a reading is
        taken inside), the loops started, nothing pending from the vote (no flags of the last
        sample, no failure, recovery, failsafe or timeout under way, no event)."""
        if self.nav_mode != "gps" or self._imu_land or not self._pos_started:
            return False
        now = imu.time_us
        nav = self.nav
        last = nav._fused_us  # as `_mode`
        if not nav._initialized or now - (last if last is not None else self._t0_us) >= (
            self._gps_timeout_us
        ):
            return False
        o = self._offset
        if o[0] or o[1] or o[2] or self.x_c is None or not self.attitude.initialized:
            return False
        last = self._last_baro_us
        if imu.baro is not None:  # taken inside: a valid reading, no regained event
            if self._baro_lost or type(now) is not int or not -(2**62) < now < 2**62:
                return False
            if not math.isfinite(nav._home_alt - float(imu.baro.pressure_alt_m)):
                return False
        elif last is not None and not self._baro_lost and now - last >= self._baro_timeout_us:
            return False
        vote = self.vote
        if vote is not None and (
            vote._flags
            or vote._busy
            or vote.failsafe is not None
            or vote.selected < 0
            or len(vote.events) != self._vote_events
        ):
            return False
        return True

    def warm_up_fast(self) -> None:
        """Load (or compile) the fast path's kernel: one call on scratch copies of the buffers
        with the argument types of real calls (so the first fast period compiles nothing): a
        level hover sample. The state is unchanged."""
        if self._fast is None or self._fast is fastpath.FAST_PURE:
            return
        z, f = (0.0, 0.0, 0.0), (0.0, 0.0, -G_M_S2)
        vote, nav = self.vote, self.nav
        vb = vote._b.copy() if vote is not None else nav._F.copy()
        ones = (*[1.0] * self.n_rotors, *self._pad)
        for use_vote, learn in ((vote is not None, True), (vote is not None, False)):
            self._fast(self._fast_out.copy(), use_vote, vb.copy(), 0.0, 0, self.cfg.dt_s,
                       (f, z, f, z), 0.0, 0.0, 0.0, False, nav._F.copy(), nav._I.copy(),
                       self.position._b.copy(), z, self.attitude._b.copy(), 0.0, self._mass,
                       self.allocator._b.copy(), self.allocator._ib.copy(), ones, ones,
                       self.estimator._F.copy(), self.estimator._I.copy(), learn, learn,
                       0.0, learn, _NO_FIX, 0, False)  # fmt: skip

    def _fast_entry_point(self, fast, args) -> None:
        """After a call of the compiled kernel through its numba dispatcher: keep the compiled
        entry point of that call's signature, called directly from then on (the dispatcher's
        type resolution of ~30 arguments, ~2-3 us a period, skipped). Every argument of a
        period has the type it had in this call: the buffers are the components' (float64 and
        int64 arrays), the rest Python floats, ints, bools and tuples of floats, by
        construction (warm_up_fast calls it with the same types)."""
        overloads = getattr(fast, "overloads", None)  # (None: the pure kernel, or a stand-in)
        if overloads is None:
            return
        cres = overloads.get(tuple(fast.typeof_pyval(a) for a in args))
        if cres is not None:
            self._fast_entry = (fast, cres.entry_point)

    def _fast_command(self, imu, imu1, att, dt: float, learn: bool, t0: float, gps, z):
        """The period through `fastpath`: u_bar (a list), the vote's flags (an int) when its
        kernel raised some (the caller goes on in Python from the vote's decisions), or None
        (the caller runs the period in Python). gps, z: the fix and its NED (NavFilter.gps_z),
        or None."""
        now = imu.time_us
        a0, g0 = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
        vote, nav = self.vote, self.nav
        have1 = sel1 = False
        if vote is not None:  # as ImuVote.update before its kernel
            if imu1 is not None:
                a1, g1 = imu1.accel_frd_m_s2, imu1.gyro_frd_rad_s
                have1 = imu1.time_us == now
                if not have1 and (sum(a1) + sum(g1)) * 0.0 != 0.0:  # untrusted: `_vote`
                    return None  # counts it (with have1 the kernel checks it: BAIL_IMU1)
            if have1:
                x = (a0, g0, a1, g1)
                sel1 = vote.selected == 1
            else:
                if vote.seen1 and now - vote._last1_us >= vote._timeout_us:
                    return None  # IMU 1 timing out: the vote decides (Python)
                x = (a0, g0, a0, g0)
            vb = vote._b
        else:
            x, vb = (a0, g0, a0, g0), nav._F  # (vb unused without a vote)
        pos, att_loop, alloc, est = self.position, self.attitude, self.allocator, self.estimator
        baro = imu.baro
        z_baro = 0.0 if baro is None else nav._home_alt - float(baro.pressure_alt_m)
        u_prev = self._u
        k_learn = learn and self._adaptive
        out, pad = self._fast_out, self._pad
        alloc.stats["calls"] += 1
        args = (out, vote is not None, vb, 1.0 if have1 else 0.0, now, dt, x, att.roll_rad,
                att.pitch_rad, att.yaw_rad, sel1, nav._F, nav._I, pos._b, self.x_c,
                att_loop._b, self.omega_z_c, self._mass, alloc._b, alloc._ib,
                (*self._lam, *pad), (*u_prev, *pad), est._F, est._I, k_learn,
                baro is not None, z_baro, z is not None, _NO_FIX if z is None else z,
                0 if gps is None else gps.time_us, self._gps_rejecting)  # fmt: skip
        fast, entry = self._fast, self._fast_entry
        try:
            if entry is not None and entry[0] is fast:
                ret = entry[1](*args)
            else:
                ret = fast(*args)
                self._fast_entry_point(fast, args)
        except (ValueError, ArithmeticError):
            if out[fastpath.STAGE] != fastpath.ALLOCATING:
                raise
            ret = None  # inside the allocation: the fallback below, as around allocate_fast
        o = out if type(out) is list else out.tolist()
        R_IB = tuple(o[_ROT : _ROT + 9])
        if ret is not None and ret < 0:
            alloc.stats["calls"] -= 1
            if ret == fastpath.BAIL_IMU1:  # nothing ran: `_vote` counts the rejected input
                return None
            if have1:  # (Python state of ImuVote.update, as before its kernel)
                vote.seen1 = True
                vote._last1_us = now
            if ret == fastpath.BAIL_PREDICT:
                accel, gyro = (a1, g1) if sel1 else (a0, g0)
                if vote is not None:
                    vote._flags = 0
                self._measured = True  # as the component path had before its predict raised
                self.R_IB, self.gyro = R_IB, gyro
                nav._bad_predict(accel, R_IB, dt)  # raises, as NavFilter.predict
            elif ret != fastpath.BAIL_GPS:  # the vote's flags: Python goes on from there
                return -ret
        accel, gyro = (a1, g1) if sel1 else (a0, g0)
        if vote is not None:
            vote._flags = 0
            if have1:
                vote.seen1 = True
                vote._last1_us = now
        self._measured = True
        self.R_IB, self.gyro = R_IB, gyro
        nav._x = None
        if baro is not None:  # as `_baro` after NavFilter.update_baro (which, the filter
            self._last_baro_us = now  # initialised, changes none of the flags `_updated` reads)
            self._baro_events(int(o[fastpath.BARO]), now)
        if z is not None:  # as `_gps` after NavFilter.update_gps
            nav.gps_outcome = did = int(o[fastpath.GPS])
            if ret == fastpath.BAIL_GPS:
                nav._updated()
            elif did == GPS_FUSED:  # (what `_updated` would read: the filter stays initialised)
                nav._fused_us = now
            jump = self._gps_fused(gps, now, (o[_X0], o[_X0 + 1], o[_X0 + 2]), True)
            if ret == fastpath.BAIL_GPS:  # the rest of the period in Python
                return self._after_nav(now, dt, R_IB, gyro, accel, jump, t0)
        self._land_t0_us = None
        pos.a_c = self.a_c = (o[0], o[1], o[2])
        self.nu_d = (o[3], o[4], o[5], o[6])
        if ret is None:  # the allocation raised
            action, u = -2, None
        else:  # fastpath.decode, inlined
            action = (ret & 7) - 2
            u = alloc.finish(ret >> 4)
            if (ret >> 3) & 1:  # NaN or out of range (the kernel's check of the same floats)
                u = None
        if u is None:
            self.fallbacks += 1
            u = u_prev
        self._u = u
        self.steps += 1
        t1 = time.perf_counter()
        self.command_time_us = (t1 - t0) * 1e6
        if learn and action == -2 and (k_learn or self.shadow is not None):
            self._pending = (gyro, accel, u_prev)  # (the estimator step did not run)
        elif learn:
            if k_learn:
                self._lam = est.finish(action)
            self.learn_time_us = (time.perf_counter() - t1) * 1e6
            self.step_time_us = self.command_time_us + self.learn_time_us
            if self.shadow is not None:
                self.shadow.update_fast(gyro, accel, u_prev)
            return u  # (to `step`, which returns an array of it: no copy needed)
        else:
            self._pending = (gyro, accel, u_prev)
        self.step_time_us = self.command_time_us
        return list(u)

    def hold(
        self,
        imu: ImuSample,
        att: AttitudeSample,
        gps: GpsSample | None = None,
        imu1: ImuSample | None = None,
    ) -> list:
        """The vehicle holds the motors at idle (disarmed, or landed before a takeoff): only the
        navigation filter runs. On entering the hold the loops are set to restart from the
        estimate at the next `command` (position loop reset, integrator empty; attitude
        reference at the measured attitude) and the command the rotors follow is idle. The
        estimator is not fed (a rotor that does not follow the command while held must not be
        learnt as a fault): lam_hat keeps what it learnt in flight, and after the release its
        update stays frozen until the thrust is back above min_thrust_ratio m g (the
        estimator's own rule), when its low-pass filters have settled. Returns u_bar = 0."""
        self._pending = None
        if not self._held:
            self._held = True
            self.x_c = None
            self._pos_started = False
            self.attitude.initialized = False
        dt = self._step_dt(imu.time_us)
        accel, gyro = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
        if (sum(accel) + sum(gyro) + att.roll_rad + att.pitch_rad + att.yaw_rad) * 0.0 == 0.0:
            R_IB = euler_to_rot(att.roll_rad, att.pitch_rad, att.yaw_rad)
            if self.vote is not None:  # the vote runs on the ground too (PX4's preflight)
                accel, gyro = self._vote(imu, imu1, R_IB, att, dt)
            self.R_IB, self.gyro = R_IB, gyro
            self.nav.predict(accel, R_IB, dt)
            if gps is not None:  # (not the vote's accelerometer reference: on the ground the
                # friction that holds the vehicle is not in the plant's specific force)
                self.nav.update_gps(gps, imu.time_us)
        else:
            self.rejected_inputs += 1
        self._u = [0.0] * self.n_rotors
        return list(self._u)

    def learn(self) -> None:
        """Effectiveness estimation eqs. (19)-(23) on the last sample given to `command` (no-op if
        there is none); the new lam_hat drives the next allocation."""
        pending = self._pending
        if pending is None:
            return
        self._pending = None
        t0 = time.perf_counter()
        if self.cfg.estimator_mode == "adaptive":  # oracle / nominal: lam_hat set from outside
            self._lam = self.estimator.update_fast(*pending)
        self.learn_time_us = (time.perf_counter() - t0) * 1e6
        self.step_time_us = self.command_time_us + self.learn_time_us  # the full period's work
        if self.shadow is not None:  # analysis only (Fig. 6 from one run): outside the timing
            self.shadow.update_fast(*pending)

    # -- two IMUs ------------------------------------------------------------------------------
    def _vote(self, imu, imu1, R_IB, att, dt: float, flags: int | None = None):
        """(accel, gyro) of the IMU the vote flies; its new events into `events`; its failsafe
        latches a landing. flags: of the vote's kernel when the fast path ran it (else None)."""
        if imu1 is not None:
            a, g = imu1.accel_frd_m_s2, imu1.gyro_frd_rad_s
            if (sum(a) + sum(g)) * 0.0 != 0.0:  # untrusted: as if none came
                imu1 = None
                self.rejected_inputs += 1
        vote = self.vote
        out = vote.update(imu, imu1, R_IB, att, dt, flags)
        ev = vote.events
        if len(ev) > self._vote_events:
            self.events.extend(ev[self._vote_events :])
            self._vote_events = len(ev)
            if vote.failsafe is not None:
                self._imu_land = True
            if vote.nav_reset:  # the estimate integrated a bad accelerometer: start again
                vote.nav_reset = False
                if self.nav.initialized:
                    self._nav_reset = True
                    self.nav.reset_at_next_fix()
        return out

    # -- sensor loss -----------------------------------------------------------------------------
    def _event(self, now_us: int, kind: str, detail: str, severity: str = "warning") -> None:
        self.events.append(
            {"t_s": now_us * 1e-6, "source": "companion", "kind": kind, "detail": detail,
             "severity": severity}
        )  # fmt: skip

    def _baro(self, baro, now: int) -> None:
        """Fuse a reading (None: none came); report a lost / returning / rejected barometer."""
        nav = self.nav
        if baro is None:
            if not self._baro_lost and now - self._last_baro_us >= self._baro_timeout_us:
                self._baro_lost = True
                self._event(now, "baro_lost", "baro lost: altitude on GPS alone")
            return
        if self._baro_lost:
            self._baro_lost = False
            self._event(now, "baro_regained", "baro regained", "notice")
        self._last_baro_us = now
        try:
            did = nav.update_baro(baro.pressure_alt_m, now, now)
        except ValueError:
            self.rejected_inputs += 1
            return
        self._baro_events(did, now)

    def _baro_events(self, did: int, now: int) -> None:
        """Events of a reading's BARO_* outcome bits: a glitch, its end, a reset."""
        if did & BARO_REJECTED and not self._baro_rejecting:
            self._baro_rejecting = True
            self._event(now, "baro_glitch", "baro glitch: readings rejected")
        elif did & BARO_FUSED and self._baro_rejecting:
            self._baro_rejecting = False
            self._event(now, "baro_glitch_end", "baro readings fused again", "notice")
        if did & BARO_REINITIALISED:
            self._baro_rejecting = False
            self._event(now, "baro_reset", "baro reset: offset re-estimated", "notice")

    def _gps(self, gps, now: int):
        """Fuse a fix; returns the jump of the estimate (NED, m) when it re-initialised the
        filter or ended an outage (to be slewed out), else None. Reports glitches."""
        nav = self.nav
        x0 = nav.position_ned_m
        was_init = nav.initialized
        try:
            nav.update_gps(gps, now)
        except ValueError:
            self.rejected_inputs += 1
            return None
        return self._gps_fused(gps, now, x0, was_init)

    def _gps_fused(self, gps, now: int, x0, was_init: bool):
        """`_gps` after the filter took the fix (nav.gps_outcome; x0: the estimate before)."""
        nav = self.nav
        did = nav.gps_outcome
        if self.vote is not None:  # GPS velocity: the accelerometers' reference
            self.vote.gps_fix(gps.time_us, gps.vel_ned_m_s)
        if (did == GPS_REJECTED or did == GPS_REINITIALISED) and not self._gps_rejecting:
            self._gps_rejecting = True
            self._event(now, "gps_glitch", f"GPS glitch: fix rejected, NIS {nav.last_nis:.3g}")
        if did == GPS_RESET or did == GPS_REINITIALISED:
            self._gps_rejecting = False
            x1 = nav.position_ned_m
            d = math.dist(x0, x1)
            if self._nav_reset:  # asked for by an IMU switch (`_vote`)
                self._nav_reset = False
                self._event(now, "imu_nav_reset", f"nav reset on IMU switch: {d:.2f} m", "notice")
            else:
                self._event(now, "gps_reset", f"GPS reset: estimate moved {d:.1f} m", "critical")
            return tuple(b - a for a, b in zip(x0, x1, strict=True))
        if did == GPS_FUSED:
            if self._gps_rejecting:
                self._gps_rejecting = False
                self._event(now, "gps_glitch_end", "GPS glitch over: fixes fused", "notice")
            if self.nav_mode in ("dead_reckoning", "land"):
                x1 = nav.position_ned_m
                return tuple(b - a for a, b in zip(x0, x1, strict=True))
        if not was_init and nav.initialized and self.nav_mode == "no_position":
            # the first fix after flying on the barometer alone: horizontally the loop held
            # its reference, vertically the estimate jumps from the barometer's to GPS altitude
            x_d, x1 = self.position.x_d, nav.position_ned_m
            return (x1[0] - x_d[0], x1[1] - x_d[1], x1[2] - x0[2])
        return None

    def _mode(self, now: int, jump) -> None:
        """The navigation mode state machine (module docstring); events on every change."""
        nav, sl = self.nav, self.cfg.sensor_loss
        mode = self.nav_mode
        if mode == "landed":
            return
        last = nav.gps_fused_us
        since = now - (last if last is not None else self._t0_us)
        lost = since >= self._gps_timeout_us
        if jump is not None:
            o = self._offset
            o[0], o[1], o[2] = o[0] + jump[0], o[1] + jump[1], o[2] + jump[2]
        if self._imu_land:  # the IMU vote's failsafe: land where it is, whatever GPS does
            if mode != "land":
                self._land_start(now)
            return
        if nav.initialized and not lost:
            if mode == "wait":  # the first fix: the position loop starts here (as before)
                x = nav.position_ned_m
                self.position.reset(x)
                if self.x_c is None:
                    self.x_c = tuple(x)
                self._pos_started = True
            elif mode != "gps":
                if not self._pos_started:
                    self._pos_started = True
                    if self.x_c is None:
                        self.x_c = tuple(nav.position_ned_m)
                o = math.sqrt(sum(x * x for x in self._offset))
                self._event(now, "gps_regained", f"GPS regained: offset {o:.2f} m slewed", "notice")
            self.nav_mode = "gps"
            self._land_t0_us = None
            return
        if not lost:
            return  # waiting for a first fix
        if mode == "wait":
            if not nav.vertical_initialized:  # no barometer either: level hover on the IMU
                if not self._no_fix_reported:
                    self._no_fix_reported = True
                    self._event(now, "no_gps", "no GPS fix, no baro: level hover", "critical")
                return
            self.nav_mode = mode = "no_position"
            self.position.reset(nav.position_ned_m)
            self._hold_d = nav.position_ned_m[2]
            self._event(now, "no_gps", "no GPS fix: baro altitude, no position", "critical")
        elif mode == "gps":
            self.nav_mode = mode = "dead_reckoning"
            why = " (glitch)" if self._gps_rejecting else ""  # details <= 39 characters
            self._event(now, "gps_lost", f"GPS lost{why}: dead reckoning, baro alt", "critical")
        if mode != "land" and since >= self._land_after_us:
            self._land_start(now)
            self._event(
                now, "gps_land", f"no GPS {sl.land_after_s:.0f} s: landing at "
                f"{sl.land_speed_m_s:.1f} m/s", "critical",
            )  # fmt: skip

    def _land_start(self, now: int) -> None:
        """Descend from the reference's altitude at land_speed_m_s over its place (level
        without a horizontal estimate)."""
        self.nav_mode = "land"
        self._land_t0_us = now
        x_d = self.position.x_d
        self._land_d0 = x_d[2]
        self._land_ne = (x_d[0], x_d[1]) if self._pos_started else None
        self._landed_since_us = None

    def _loop_inputs(self, now: int, dt: float):
        """(x_c, x, v) for the position loop in the current mode; slews a reset offset out."""
        nav, sl = self.nav, self.cfg.sensor_loss
        x, v = nav.position_ned_m, nav.velocity_ned_m_s
        o = self._offset
        if o[0] or o[1] or o[2]:  # x - offset: the loop sees no jump; offset -> 0 at <= v_max
            rate, tau = sl.reset_slew_speed_m_s * dt, sl.reset_slew_time_s
            for a, b in ((0, 2), (2, 3)):  # horizontal as a vector, vertical
                n = math.sqrt(sum(o[i] * o[i] for i in range(a, b)))
                if n < 1e-6:
                    o[a:b] = [0.0] * (b - a)
                    continue
                f = 1.0 - min(n * dt / tau, rate) / n
                for i in range(a, b):
                    o[i] *= f
            x = (x[0] - o[0], x[1] - o[1], x[2] - o[2])
        mode = self.nav_mode
        x_c = self.x_c
        if mode == "land":
            d_c = self._land_d0 + sl.land_speed_m_s * (now - self._land_t0_us) * 1e-6
            ne = self._land_ne
            if ne is None:  # no horizontal estimate: level
                x_d = self.position.x_d
                ne = (x_d[0], x_d[1])
                x, v = (ne[0], ne[1], x[2]), (0.0, 0.0, v[2])
            x_c = (ne[0], ne[1], d_c)
            self._land_detector(now)
        elif mode == "no_position":  # horizontally neutral (no error, no reference motion)
            x_d = self.position.x_d
            x_c = (x_d[0], x_d[1], self._hold_d)
            x, v = (x_d[0], x_d[1], x[2]), (0.0, 0.0, v[2])
        return x_c, x, v

    def _land_detector(self, now: int) -> None:
        """Touchdown: the reference keeps descending, the vehicle does not (the estimate; with
        no live IMU, whose estimate runs on a thrust model, the last GPS fix)."""
        if self._measured:
            below = self.position.x_d[2] - self.nav.position_ned_m[2]
            vd = self.nav.velocity_ned_m_s[2]
        elif self._raw_fix is not None:
            below = self.position.x_d[2] - self._raw_fix[0]
            vd = self._raw_fix[1]
        else:
            below = vd = 0.0
        if below >= 1.0 and abs(vd) < 0.2:
            if self._landed_since_us is None:
                self._landed_since_us = now
            elif now - self._landed_since_us >= self._landed_after_us:
                self.nav_mode = "landed"
                self._event(now, "landed", "landed: motors off", "critical")
        else:
            self._landed_since_us = None

    def _frame(self):
        """The local NED frame about home (built when first needed)."""
        if self._local is None:
            from hexftc.model.geodesy import LocalFrame

            self._local = LocalFrame(*self.home_lla)
        return self._local

    @property
    def u_bar(self) -> np.ndarray:
        """The last command u_bar (N,) in [0, 1] (what the rotors are following)."""
        return np.array(self._u)

    @property
    def lam_hat(self) -> np.ndarray:
        """The effectiveness (N,) driving the allocation: the estimate (adaptive mode), the true
        value (oracle) or ones (nominal)."""
        return np.array(self._lam)

    def _nu_alloc_list(self) -> list:
        problem = getattr(self.allocator, "problem", None)
        if problem is not None:  # the internal lists are N trusted floats: skip the checks
            return problem.nu_achieved_list(self._u, self._lam)
        return self.allocator.nu_achieved(self._u, self._lam).tolist()

    @property
    def nu_alloc(self) -> np.ndarray:
        """B Lambda_hat u(u_bar): the virtual control the last command achieves under lam_hat."""
        return np.array(self._nu_alloc_list())

    def trace_lists(self) -> tuple[list, list, list]:
        """(lam_hat, u_bar, nu_alloc) as lists of Python floats: the values of `lam_hat`,
        `u_bar` and `nu_alloc` without building arrays (a trace row every period)."""
        return list(self._lam), list(self._u), self._nu_alloc_list()

    def trace_writer(self):
        """A compiled writer of this controller's trace rows, write(row, t_s): into `row`
        (float64, hexftc.outputs.trace.controller_layout(N)) the values of
        controller_values(self, t_s), from the components' buffers (`tracerow`, one kernel
        call). None on the pure path (or with components whose buffers are not float64)."""
        kernel, sh = tracerow.CONTROLLER_ROW_J, self.shadow
        nav, pos, att = self.nav, self.position, self.attitude
        sh_F = sh._F if sh is not None else np.zeros(1)
        problem = getattr(self.allocator, "problem", None)
        if kernel is None or type(problem) is not Problem:
            return None
        if not all(type(b) is np.ndarray for b in (nav._F, pos._b, att._b, sh_F)):
            return None
        n = self.n_rotors
        o = np.zeros(tracerow.O_SIZE, np.int64)
        o[tracerow.O_N], o[tracerow.O_NAV_X] = n, _navigation._F.x
        o[tracerow.O_POS_XD] = _position._L.x_d
        o[tracerow.O_ATT_ZD], o[tracerow.O_ATT_OMEGA_D] = _attitude._L.z_d, _attitude._L.omega_d
        o[tracerow.O_SH_LAM] = sh._FL.lam if sh is not None else 0
        o[tracerow.O_SHADOW], o[tracerow.O_NSS] = sh is not None, self.cfg.nss
        alloc = np.array([*(b for r in problem._B for b in r), *problem._u_min,
                          *problem._u_span, *(0.0,) * n])  # fmt: skip
        nav_F, pos_b, att_b, nan3 = nav._F, pos._b, att._b, (math.nan,) * 3
        pad = (0.0,) * (tracerow.X_U - tracerow.X_LAM - n)  # x: one length for every N

        def write(row, t_s):
            x_c = self.x_c
            x = (*(nan3 if x_c is None else x_c), self.omega_z_c, *self.gyro, *self.R_IB,
                 *self.nu_d, self.step_time_us, *self._lam, *pad, *self._u, *pad)  # fmt: skip
            kernel(row, t_s, x, self._pos_started, nav_F, pos_b, att_b, sh_F, alloc, o)

        return write

    def detected_flags(self) -> tuple:
        """`detected` as a tuple of Python bools (the same comparisons, no array)."""
        th = self.cfg.estimator.lambda_TH
        return tuple([x < th for x in self._lam])

    # -- outputs for telemetry and traces --------------------------------------------------------
    @property
    def x_d(self) -> np.ndarray:
        return np.array(self.position.x_d)

    @property
    def v_d(self) -> np.ndarray:
        return np.array(self.position.v_d)

    @property
    def position_started(self) -> bool:
        """True once the navigation filter has a fix and the position loop runs."""
        return self._pos_started

    @property
    def detected(self) -> np.ndarray:
        return np.array(self.detected_flags())


def build_controller(scenario, overrides: dict | None = None) -> Controller:
    """The controller for a scenario (its vehicle, home and `[controller]` table; `overrides`
    on top). `hexftc sim` and the companion process both build theirs here."""
    return Controller(
        vehicle=scenario.vehicle,
        config=controller_config(scenario, overrides),
        home_lla=tuple(scenario.home_lla),
    )
