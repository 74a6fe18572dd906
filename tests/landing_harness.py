"""In-process flights of the plant's autopilot objects with the companion's controller: the
navigator, the land detector (`sitl.autopilot.landing`), the fallback controller, the plant,
its sensors and `hexftc.control` in one loop, wired as `sitl.autopilot.node` wires them (the
navigator's target to the controller, motors at zero and the controller held while the
navigator is not engaged, the detector fed with the samples and the applied command, the
fallback taking over at a link loss with the controller's last lam_hat). No sockets: a flight
of 15 s takes well under a second, so every rotor x every landing path can be flown.
"""

from __future__ import annotations

import math

from hexftc.control.controller import build_controller
from hexftc.model.geodesy import LocalFrame
from hexftc.scenario.config import FailsafeConfig
from hexftc.scenario.timeline import Timeline
from sitl.autopilot import modes
from sitl.autopilot.landing import LandDetectorSettings, LandingMonitor
from sitl.autopilot.navigator import Navigator
from sitl.autopilot.scenario_driver import scenario_item
from sitl.build import build_plant
from sitl.fallback import FallbackController

DT_US = 3000
ZERO_U = (0.0,) * 6


def fly(scenario, actions=(), link_loss_s=None, seed=None, t_max_s=None, after_disarm_s=1.0):
    """Fly `scenario` in process. `actions`: (t_s, callable(navigator)) as a ground station's
    commands (LAND, RTL, ...); `link_loss_s`: the companion goes silent then (the fallback
    flies). Stops `after_disarm_s` after the disarm that follows a landing. Returns a dict."""
    sc = scenario
    seed = sc.seed if seed is None else seed
    plant, sensors = build_plant(sc, seed)
    ctrl = build_controller(sc)
    frame = LocalFrame(*sc.home_lla)
    veh = plant.vehicle
    nav = Navigator(
        tuple(sc.initial_position_ned_m),
        on_ground=plant.on_ground,
        armed=sc.armed,
        ground_z_m=plant.ground_z_m,
        to_ned=frame.to_ned,
        home_alt_amsl_m=sc.home_lla[2],
    )
    if sc.mission:
        nav.set_mission([scenario_item(frame, k, it) for k, it in enumerate(sc.mission)])
    cfg = sc.failsafe if sc.failsafe is not None else FailsafeConfig()
    landing = LandingMonitor(
        veh,
        LandDetectorSettings(trigger_s=cfg.land_detect_s, vz_max_m_s=cfg.land_detect_speed_m_s),
        landed=nav.landed,
    )
    fb = FallbackController(veh, cfg)
    timeline = Timeline(sc)  # as the plant process steps it
    actions = sorted(actions, key=lambda a: a[0])
    ai = 0
    gps_ned = None
    u_applied = (veh.u_bar_hover,) * 6 if nav.engaged else ZERO_U  # the node's start
    lost = cut = False
    t_end = sc.duration_s if t_max_s is None else t_max_s
    rows = []  # (t, d_true, vd_true, armed, landed, engaged, yaw rate true rad/s)
    events = []
    t_disarm = None
    k = 0
    while True:
        t_us = k * DT_US
        t = t_us * 1e-6
        if t > t_end + 1e-9:
            break
        due = timeline.due(t)
        for f in due.faults:
            plant.set_effectiveness(f.rotor, f.effectiveness)
        if due.mission_start:
            nav.arm()
            nav.set_mode(modes.MISSION) if nav.mission else nav.takeoff(None)
        for c in due.commands:
            if nav.offboard_target(tuple(c.position_ned_m)):
                ctrl.set_position_command(c.position_ned_m, math.radians(c.yaw_rate_deg_s))
        while ai < len(actions) and actions[ai][0] <= t + 1e-9:
            actions[ai][1](nav)
            ai += 1
        st = plant.state_tuple()
        pos = gps_ned if gps_ned is not None else st[0:3]
        target = nav.tick(t, pos, landing.velocity_ned_m_s(), landing.landed)
        if target is not None:
            ctrl.set_position_command(target, 0.0)
        for e in nav.events:
            events.append(e)
            if e["kind"] == "disarmed" and t_disarm is None:
                t_disarm = e["t_s"]
        nav.events = []
        engaged = nav.engaged
        imu, att, gps = sensors.sample(plant, t_us)
        if gps is not None:
            gps_ned = frame.to_ned(gps.lat_deg, gps.lon_deg, gps.alt_m)
        fb.observe(imu, att, gps)
        flying_fb = lost and not cut
        lam = fb.lam if flying_fb else tuple(ctrl.lam_hat.tolist())  # the same floats
        landing.observe(imu, att, gps, u_applied, lam)
        landing.update(DT_US * 1e-6, nav.descending or flying_fb)
        if link_loss_s is not None and not lost and t + 1e-9 >= link_loss_s and engaged:
            lost = True
            fb.set_effectiveness(tuple(float(x) for x in ctrl.lam_hat))
            fb.engage()
            events.append({"t_s": t, "kind": "link_loss"})
        if lost:
            if not cut and nav.landed:
                cut = True
                events.append({"t_s": t, "kind": "failsafe_landed"})
            u = ZERO_U if cut else fb.command(imu, att, DT_US * 1e-6)
        elif engaged:
            u = ctrl.step(imu, att, gps)
        else:
            u = ctrl.hold(imu, att, gps)
        u_applied = tuple(u) if engaged else ZERO_U
        rows.append((t, st[2], st[5], nav.armed, nav.landed, engaged, st[12]))
        if t_disarm is not None and t > t_disarm + after_disarm_s:
            break
        if plant.crashed:
            break
        plant.step(u_applied, DT_US * 1e-6)
        k += 1
    return {
        "plant": plant,
        "navigator": nav,
        "events": events,
        "rows": rows,
        "touchdowns": [e for e in plant.events if e["kind"] == "touchdown"],
        "t_disarm": t_disarm,
        "landing": landing,
        "controller": ctrl,
    }
