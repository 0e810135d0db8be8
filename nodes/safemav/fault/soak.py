"""False-alarm soak of the motor-health EKF (issue 7): long aggressive *healthy* flight, count declarations.

Pure closed loop (no ROS): the simulator plant at 1 kHz with gusty wind and IMU noise, the NMPC and the
allocation at 100 Hz on the true state, the health EKF at 400 Hz on the noisy IMU — the same cores and
parameter files as the graph.  The reference cycles through aggressive manoeuvres: the thesis 4.8.1 step
(2 m + 180° yaw), 2 m/s square legs and hard stops.  Any motor declared failed is a false alarm.

    python -m safemav.fault.soak --minutes 20 [--seed 1] [--gust 0.8] [--json]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time

import numpy as np

from safemav.common import params as P
from safemav.common import quat

FILES = ["params/vehicles/hex_bidir.yaml", "params/controllers/nmpc.yaml", "params/controllers/allocation.yaml",
         "params/controllers/fault.yaml"]

# (duration s, position, yaw deg): a cycle of hard steps (they are what produced false alarms in the
# thesis).  The first is the thesis 4.8.1 step ((1, 0, 3) -> (-1, 0, 1): 2.83 m and 180 deg); no step is
# larger.  (An earlier cycle had a 3.64 m + 180 deg step; in 0.8 m/s gusts the NMPC lost the vehicle
# in it once in 50 cycles, at 896 s: a raw step beyond the thesis's is a controller limit, not a
# false-alarm test.)
CYCLE = [(4.0, (1.0, 0.0, 3.0), 0.0), (4.0, (-1.0, 0.0, 1.0), 180.0), (3.0, (-1.0, 2.0, 2.0), 90.0),
         (3.0, (1.0, 1.0, 2.5), -90.0), (4.0, (0.0, 0.0, 2.0), 0.0)]


IMU_AT = {2: 0.003, 4: 0.002, 7: 0.003, 9: 0.002}     # plant step index in a 10 ms tick → dt since last


def run(minutes: float, seed: int = 1, gust: float = 0.8, progress=None, sets=(), alloc_sets=()) -> dict:
    from pathlib import Path
    from safemav.allocation.core import Allocator
    from safemav.allocation.params import AllocationNodeParams, with_idle
    from safemav.fault.core import HealthEkf, deliverable
    from safemav.fault.params import FaultNodeParams
    from safemav.nmpc.core import Nmpc, NmpcReference
    from safemav.nmpc.params import NmpcNodeParams
    from safemav.sim.core import Plant
    from safemav.sim.schema import SimConfig
    root = Path(__file__).resolve().parents[3]
    files = [root / f for f in FILES]
    cfg = P.load(SimConfig, files[:1], "sim")
    wind = dataclasses.replace(cfg.plant.wind, steady_mps=(0.5 * gust, 0.3 * gust, 0.0),
                               gust_sigma_mps=(gust, gust, gust / 3))
    plant = Plant(cfg.vehicle, dataclasses.replace(cfg.plant, wind=wind, seed=seed), seed=seed)
    npar = P.load(NmpcNodeParams, files, "nmpc")
    npar = dataclasses.replace(npar, deadline_ms=1e6)      # repeatable: no wall-clock fallbacks
    apar = P.load(AllocationNodeParams, files, "allocation", [f"allocation.{x}" for x in alloc_sets])
    nm, al = Nmpc(npar), Allocator(with_idle(apar))     # healthy flight, as the allocation node
    ekf = HealthEkf(P.load(FaultNodeParams, files, "fault", [f"fault.{x}" for x in sets]))
    w_hover = float(cfg.vehicle.propulsion.omega_from_thrust(cfg.vehicle.hover_thrust_n / 6))
    plant.set_state(r_WB=[0.0, 0.0, 2.0], omega=np.full(6, w_hover), on_ground=False)   # in flight, spun up
    steps = int(minutes * 60 * 100)
    cyc_T = sum(c[0] for c in CYCLE)
    alarms, max_tilt, max_wdot, f = [], 0.0, 0.0, np.zeros(6)
    w_prev = np.zeros(3)
    wall0 = time.perf_counter()
    for k in range(steps):
        t = k * 0.01
        tc, i = t % cyc_T, 0
        while tc >= CYCLE[i][0]:
            tc -= CYCLE[i][0]
            i += 1
        _, r_ref, yaw_ref = CYCLE[i]
        st = plant.state
        x = np.concatenate([st.r_WB, st.q_WB, st.v_WB, st.w_B])
        sol = nm.solve(x, NmpcReference.hover(r_ref, math.radians(yaw_ref), npar))
        res = al.allocate(sol.u0, t)
        f = res.f
        volt = plant.battery().voltage_v          # the fault node's /battery
        cmd = cfg.vehicle.propulsion.command_from_thrust(f, volt)   # what the MAVLink node sends
        for j in range(10):
            plant.step(0.001, cmd)
            if j in IMU_AT:                                # 400 Hz on the 1 kHz plant: 3, 2, 3, 2 ms
                imu = plant.imu()
                est = ekf.step(IMU_AT[j], deliverable(f, cfg.vehicle.propulsion, volt), imu.gyro_B, imu.acc_B[2])
                for m in est.newly_failed:
                    alarms.append({"t_s": round(t, 3), "motor": int(m) + 1})
        st = plant.state
        roll, pitch, _ = quat.to_euler(st.q_WB)
        max_tilt = max(max_tilt, abs(roll), abs(pitch))
        max_wdot = max(max_wdot, float(np.linalg.norm(st.w_B - w_prev) / 0.01))
        w_prev = st.w_B.copy()
        if st.crashed:
            break
        if progress and k % 6000 == 0:
            progress(f"t {t / 60:5.1f} / {minutes:g} min, alarms {len(alarms)}, {time.perf_counter() - wall0:6.0f} s wall")
    flown = plant.t
    return {"name": "fault_soak", "simulated_min": flown / 60.0, "seed": seed, "gust_sigma_mps": gust,
            "false_alarms": len(alarms), "alarms": alarms[:20], "crashed": bool(plant.state.crashed),
            "max_tilt_deg": math.degrees(max_tilt), "max_angular_accel_radps2": max_wdot,
            "wall_s": time.perf_counter() - wall0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m safemav.fault.soak")
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--gust", type=float, default=0.8, help="gust sigma [m/s]")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="key=value", help="fault-EKF parameter override")
    ap.add_argument("--alloc-set", action="append", default=[], metavar="key=value", help="allocation parameter override")
    a = ap.parse_args(argv)
    res = run(a.minutes, a.seed, a.gust, progress=None if a.json else (lambda s: print(s, flush=True)), sets=a.set, alloc_sets=a.alloc_set)
    print(json.dumps(res) if a.json else json.dumps(res, indent=2))
    return 0 if res["false_alarms"] == 0 and not res["crashed"] else 1


if __name__ == "__main__":
    sys.exit(main())
