"""The estimator's noise model (params/controllers/estimation.yaml) against the sensors the simulator
models for every vehicle (params/vehicles/*.yaml, sim.plant.imu / .mocap): the pose noise is the
motion capture's, the IMU process noise is at least the simulated IMU's (inflated for vibration and
unmodelled effects: conservative, never overconfident)."""
from pathlib import Path

import pytest
import yaml

from safemav.common.params import build
from safemav.estimation.params import EstimationParams

ROOT = Path(__file__).resolve().parents[2]


def _estimation() -> EstimationParams:
    doc = yaml.safe_load((ROOT / "params" / "controllers" / "estimation.yaml").read_text())
    flat = {}

    def walk(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            else:
                flat[f"{prefix}{k}"] = (v, "estimation.yaml")
    walk(doc["estimation"]["ros__parameters"])
    for k in ("publish_every", "pose_topic"):          # the node's, not the core's
        flat.pop(k, None)
    return build(EstimationParams, flat)


@pytest.mark.parametrize("vehicle", sorted(p.name for p in (ROOT / "params" / "vehicles").glob("*.yaml")))
def test_the_filter_models_the_simulated_sensors(vehicle):
    est = _estimation()
    plant = yaml.safe_load((ROOT / "params" / "vehicles" / vehicle).read_text())["sim"]["ros__parameters"]["plant"]
    imu, mocap = plant["imu"], plant["mocap"]
    assert est.pose.sigma_r_m == pytest.approx(float(mocap["pos_noise_m"])), vehicle
    assert est.pose.sigma_q_rad == pytest.approx(float(mocap["att_noise_rad"])), vehicle
    for key in ("acc_noise_density", "gyro_noise_density", "acc_bias_rw", "gyro_bias_rw"):
        assert getattr(est.imu, key) >= float(imu[key]), f"estimation.imu.{key} below the simulated IMU's ({vehicle})"
