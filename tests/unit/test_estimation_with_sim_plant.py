"""Estimation core fed by the team's simulator core (safemav.sim): frame and sign conventions agree."""
import math

import numpy as np

from safemav.common import quat
from safemav.estimation import Eskf
from safemav.sim.core import Plant


def test_eskf_tracks_the_simulated_plant_through_a_tumbling_fall():
    pl = Plant(seed=3)
    pl.set_state(r_WB=[0.0, 0.0, 30.0], on_ground=False)
    f = Eskf()
    hover = pl.mass_kg * 9.81 / 6
    seq, e_r, e_th, reasons = 0, [], [], []
    for k in range(3000):                       # 3 s at 1 kHz, open loop: it tumbles and falls
        t = pl.t
        d = 0.15 * np.array([math.sin(2 * t), math.cos(1.3 * t), -math.sin(2 * t), -math.cos(1.3 * t),
                             math.sin(0.7 * t), -math.sin(0.7 * t)])
        pl.step_thrust(0.001, hover + d)
        if math.floor(pl.t * 400 + 1e-9) != math.floor((pl.t - 0.001) * 400 + 1e-9):
            s = pl.imu()
            assert f.propagate(s.t, s.acc_B, s.gyro_B)
        mc = pl.mocap()
        if mc is not None and mc.seq != seq:
            seq = mc.seq
            reasons.append(f.update_pose(mc.t_capture, mc.r_WV, mc.q_WV).reason)
        if k % 20 == 0 and pl.t > 0.5:
            e, st = f.output(pl.t), pl.state
            assert e.status == "ok"
            e_r.append(np.linalg.norm(e.r_WB - st.r_WB))
            e_th.append(quat.angle_between(e.q_WB, st.q_WB))
    st = pl.state
    assert not st.crashed and np.linalg.norm(st.w_B) > 3.0 and st.v_WB[2] < -10.0   # it was a hard case
    assert reasons.count("ok") >= len(reasons) - 5
    assert np.sqrt(np.mean(np.square(e_r))) < 0.02 and max(e_r) < 0.05
    assert np.sqrt(np.mean(np.square(e_th))) < 0.01
