"""Motor-failure recovery in the pure closed loop (real plant, NMPC, allocation, health EKF):
issue 7 goals — recovered (within 0.2 m and 15 deg), altitude loss <= 0.3 m."""
import pytest

from safemav.recovery.harness import PLANT_AS_MODEL, Case, Setup, run


@pytest.fixture(scope="module")
def setup():
    # the recovery logic on the controllers' model; the mismatched plant is flown by the motor-failure
    # scenarios (tests/scenario/test_motor_failure.py)
    return Setup(PLANT_AS_MODEL)


def test_motor1_hover_recovers(setup):
    r = run(setup, Case(motor=0, scenario="hover", seed=0, imu_noise=True))
    assert r.detected and not r.wrong_motor and r.detect_delay_s < 0.2
    assert not r.crashed
    assert r.recovered, r.row()
    assert r.alt_loss_m <= 0.3
    assert r.final_pos_err_m < 0.05 and r.final_yaw_err_deg < 10.0
    assert [s for _, s in r.stages] == ["stabilise", "recover"]
    assert r.reversals <= 3                       # the opposite motor does not chatter


def test_motor3_square_recovers(setup):
    # thesis Fig 4.18: motor 3 switched off while flying the 2 m square at 1 m/s
    r = run(setup, Case(motor=2, scenario="square", seed=1, imu_noise=True))
    assert r.detected and not r.wrong_motor
    assert r.recovered, r.row()
    assert r.alt_loss_m <= 0.3
    assert r.rmse_post_m < 0.15


def test_without_policy_the_vehicle_is_lost(setup):
    # the behaviour before the policy (only set_failed in the allocation): the test above could fail
    from safemav.common import params as P
    from safemav.recovery.policy import RecoveryParams
    off = P.build(RecoveryParams, {"enabled": (False, "test")})
    r = run(setup, Case(motor=0, scenario="hover", seed=0, imu_noise=True, duration_s=4.0), off)
    assert not r.recovered and r.alt_loss_m > 0.3


@pytest.mark.parametrize("motor", [0, 2, 3])
def test_isolation_names_the_failed_motor_not_its_neighbours(setup, motor):
    """Hover, seed 2: the plain EKF spreads the loss over the failed motor's neighbours (motor 1:
    detected only after 0.68 s, the vehicle lost; motors 3 and 4: a neighbour declared).  The
    isolation's change-point test names the failed motor, fast."""
    r = run(setup, Case(motor=motor, scenario="hover", seed=2, imu_noise=True, duration_s=4.0))
    assert r.detected and not r.wrong_motor and r.detect_delay_s < 0.12, r.row()
    assert not r.crashed and r.alt_loss_m <= 0.3


def test_plain_ekf_confuses_the_neighbours_on_the_same_data():
    """The cases above without the isolation (the test above could fail). Motor 4: a neighbour declared.
    (Motors 1 and 3 were confused too before the thrust scale of session 12; with its first look after
    the start the plain EKF finds them in 0.11 s, and without it: motor 1 after 0.68 s, motor 3 wrong.)"""
    s = Setup(["fault.isolate=false"] + PLANT_AS_MODEL)
    r = run(s, Case(motor=3, scenario="hover", seed=2, imu_noise=True, duration_s=4.0))
    assert r.wrong_motor or not r.detected or r.detect_delay_s > 0.12
