"""Moving-platform contact of the simulated plant (safemav.sim.platform)."""
import numpy as np

from safemav.sim.core import Plant
from safemav.sim.platform import PlatformContact, PlatformParams
from safemav.tracking.vehicle import GroundVehicle, GroundVehicleParams


def _plant(speed=4.0):
    pl = Plant(seed=3)
    pp = PlatformParams(enabled=True, speed=speed, arrive_s=0.0, seed=3)
    g = pl.params.ground
    pl.contact = PlatformContact(pp, g.gear_height_m, g.crash_speed_mps)
    gv = GroundVehicle(GroundVehicleParams(speed=speed, arrive_s=0.0, seed=3))
    return pl, gv


def test_falling_onto_the_deck_lands_and_rides_with_it():
    pl, gv = _plant()
    s = gv.state(0.0)
    r0 = s["r_WT"] + np.array([0.2, -0.1, 0.4])
    pl.set_state(r_WB=r0, v_WB=s["v_WT"], on_ground=False)
    for _ in range(2000):                      # 2 s with the motors off
        pl.step(0.001, np.zeros(6))
    st = pl.state
    s = gv.state(pl.t)
    assert st.on_ground and not st.crashed
    assert len(pl.contact.touchdowns) == 1
    td = pl.contact.touchdowns[0]
    assert 0.5 < td["impact_mps"] < 3.5        # fell ~0.3 m: ~2.4 m/s relative to the deck
    # carried with the deck: same offset, same velocity, resting height = deck + gear
    assert np.linalg.norm(st.r_WB[:2] - s["r_WT"][:2]) < 0.3
    np.testing.assert_allclose(st.v_WB[:2], s["v_WT"][:2], atol=2e-3)   # deck state cached for 5 ms
    assert abs(st.r_WB[2] - (s["r_WT"][2] + pl.params.ground.gear_height_m)) < 1e-6


def test_missing_the_deck_falls_to_the_ground():
    pl, gv = _plant()
    s = gv.state(0.0)
    C = np.array([[np.cos(s["yaw"]), -np.sin(s["yaw"])], [np.sin(s["yaw"]), np.cos(s["yaw"])]])
    r0 = s["r_WT"] + np.r_[C @ np.array([0.0, 2.0]), 0.4]    # 2 m to the side of the deck
    pl.set_state(r_WB=r0, v_WB=np.zeros(3), on_ground=False)
    for _ in range(2000):
        pl.step(0.001, np.zeros(6))
    assert not pl.contact.touchdowns
    assert pl.state.r_WB[2] < 0.2


def test_full_thrust_lifts_off_the_deck():
    pl, gv = _plant(speed=2.0)
    s = gv.state(0.0)
    pl.set_state(r_WB=s["r_WT"] + np.array([0.0, 0.0, 0.2]), v_WB=s["v_WT"], on_ground=False)
    for _ in range(1000):
        pl.step(0.001, np.zeros(6))
    assert pl.state.on_ground
    z_rest = pl.state.r_WB[2]
    for _ in range(1000):
        pl.step(0.001, np.full(6, 0.9))
    assert not pl.contact.on and pl.state.r_WB[2] > z_rest + 0.2
