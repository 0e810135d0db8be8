"""Grey-box identification of the emulated PX4 attitude loop and thrust map (thesis 3.4.2).

The linear MPC of Chapter 3 models the closed-loop attitude as (eq 3.4)
``theta_dd = -b_tt theta - b_td theta_d + b_tr theta_r`` (same for phi), the translational
damping c_x, c_y, c_z of eq 3.3, and the hover thrust command T_ff against battery voltage
(Fig 3.4).  :func:`identify` flies the emulator (no sockets) in OFFBOARD attitude mode: a
position-hold outer loop keeps it near a point while a multi-sine excites roll and pitch, then
fits those coefficients by least squares.  Pure computation: returns plain numbers.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from safemav.common import quat

from .core import Plant
from .px4 import MAIN_OFFBOARD, Setpoint


def _excitation(t: float, amp: float) -> tuple[float, float]:
    fr = (0.3, 0.7, 1.3, 2.1, 3.4)
    ph = (0.0, 1.1, 2.3, 0.4, 1.7)
    a = amp / len(fr) * 2.0
    pitch = sum(a * math.sin(2 * math.pi * f * t + p) for f, p in zip(fr, ph))
    roll = sum(a * math.sin(2 * math.pi * f * t + p + 0.9) for f, p in zip(fr, ph))
    return roll, pitch


def _fit_second_order(ang, rate, ref, dt):
    """theta_dd = -b1 theta - b2 theta_d + b3 theta_r (least squares on central differences)."""
    acc = (rate[2:] - rate[:-2]) / (2 * dt)
    X = np.column_stack([-ang[1:-1], -rate[1:-1], ref[1:-1]])
    b, *_ = np.linalg.lstsq(X, acc, rcond=None)
    return b


def simulate_second_order(b, ref, dt, x0=(0.0, 0.0)):
    th, thd = x0
    out = np.empty(len(ref))
    for k, r in enumerate(ref):
        out[k] = th
        thdd = -b[0] * th - b[1] * thd + b[2] * r
        thd += thdd * dt
        th += thd * dt
    return out


def identify(duration_s: float = 20.0, seed: int = 0, amp_rad: float = 0.12, vehicle_file: str | None = None,
             soc_levels=(1.0, 0.6, 0.3)) -> dict:
    """Identify b (eq 3.4), c (eq 3.3) and T_ff(V) (Fig 3.4) from the emulator."""
    from .emulator import EmulatorParams, Px4Emulator, load_vehicle
    vehicle, pp = load_vehicle(vehicle_file)
    pp = dataclasses.replace(pp, imu=dataclasses.replace(pp.imu, enabled=False))
    plant = Plant(vehicle, pp, seed=seed)
    emu = Px4Emulator(plant, EmulatorParams(), udp=None, bind=None)
    fcu = emu.fcu
    fcu.takeoff(plant.t, plant.state, 2.0)
    while fcu.mode_name != "LOITER" or plant.t < 6.0:
        emu.tick()
    hold = np.array(plant.state.r_WB)
    dt = emu.p.tick_s
    log = []
    t0 = plant.t

    def command(t, st):
        # outer position hold (the emulator's own PX4-like position loop) + excitation
        a_sp, yaw_sp = fcu._position_control(t, dt, st, (0, 0), None)
        q_hold, thrust = fcu._acc_to_attitude(st, a_sp, yaw_sp)
        r0, p0, y0 = quat.to_euler(q_hold)
        dr, dp = _excitation(t - t0, amp_rad)
        return quat.from_euler(r0 + dr, p0 + dp, y0), thrust, r0 + dr, p0 + dp

    st = plant.state
    q_sp, thr, _, _ = command(plant.t, st)
    for _ in range(5):
        fcu.on_setpoint(Setpoint("attitude", plant.t, q_WB=q_sp, thrust=thr))
    fcu.hold_r = hold.copy()
    ok, why = fcu.request_mode(plant.t, MAIN_OFFBOARD, 0, st)
    if not ok:
        raise RuntimeError(why)
    fcu.hold_r = hold.copy()
    while plant.t < t0 + duration_s:
        st = plant.state
        fcu.hold_r = hold.copy()
        q_sp, thr, roll_r, pitch_r = command(plant.t, st)
        fcu.on_setpoint(Setpoint("attitude", plant.t, q_WB=q_sp, thrust=thr))
        emu.tick()
        s = plant.state
        roll, pitch, _ = quat.to_euler(s.q_WB)
        log.append([plant.t, roll, pitch, roll_r, pitch_r, *s.v_WB, *s.a_WB, thr, plant.battery().voltage_v])
    L = np.array(log)
    roll, pitch, roll_r, pitch_r = L[:, 1], L[:, 2], L[:, 3], L[:, 4]
    roll_d = np.gradient(roll, dt)
    pitch_d = np.gradient(pitch, dt)
    b_theta = _fit_second_order(pitch, pitch_d, pitch_r, dt)
    b_phi = _fit_second_order(roll, roll_d, roll_r, dt)
    fit = {}
    for name, ang, ref, b in (("theta", pitch, pitch_r, b_theta), ("phi", roll, roll_r, b_phi)):
        sim = simulate_second_order(b, ref, dt, (ang[0], (ang[1] - ang[0]) / dt))
        fit[name] = float(1.0 - np.sum((sim - ang) ** 2) / np.sum((ang - ang.mean()) ** 2))
    # translational damping (eq 3.3, in W with yaw = 0 so N = W): a_x = g theta - c_x v_x
    g = 9.81
    vx, vy, ax, ay = L[:, 5], L[:, 6], L[:, 8], L[:, 9]
    c_x = float(np.linalg.lstsq(-vx[:, None], ax - g * pitch, rcond=None)[0][0])
    c_y = float(np.linalg.lstsq(-vy[:, None], ay + g * roll, rcond=None)[0][0])
    # hover thrust command vs voltage (Fig 3.4): a level hover at several states of charge
    tff = []
    for soc in soc_levels:
        pps = dataclasses.replace(pp, battery=dataclasses.replace(pp.battery, soc_init=float(soc)))
        pl = Plant(vehicle, pps, seed=seed)
        em = Px4Emulator(pl, EmulatorParams(), udp=None, bind=None)
        em.fcu.takeoff(pl.t, pl.state, 1.5)
        cmds, volts = [], []
        while pl.t < 8.0:
            info = em.tick()
            if pl.t > 5.0:
                cmds.append(float(np.mean(info.motor_cmd)))
                volts.append(info.battery.voltage_v)
        tff.append((float(np.mean(volts)), float(np.mean(cmds))))
    V = np.array(tff)
    slope, icpt = np.polyfit(V[:, 0], V[:, 1], 1) if len(V) > 1 else (0.0, float(V[0, 1]))
    return {"name": "identify_attitude", "vehicle": vehicle.name, "duration_s": duration_s,
            "b_theta": [float(x) for x in b_theta], "b_phi": [float(x) for x in b_phi],
            "fit_r2_theta": fit["theta"], "fit_r2_phi": fit["phi"], "c_x": c_x, "c_y": c_y,
            "hover_command_vs_voltage": tff, "hover_command_slope_per_v": float(slope),
            "hover_command_intercept": float(icpt)}
