"""The estimator's noise model (params/controllers/estimation.yaml) is the one of the sensors the
simulator models for every vehicle (params/vehicles/*.yaml, sim.plant.imu / .mocap): a change of one
without the other makes the filter inconsistent on simulated flights."""
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
EST = yaml.safe_load((ROOT / "params" / "controllers" / "estimation.yaml").read_text())["estimation"]["ros__parameters"]
PAIRS = [("imu", "acc_noise_density", "imu", "acc_noise_density"),
         ("imu", "gyro_noise_density", "imu", "gyro_noise_density"),
         ("imu", "acc_bias_rw", "imu", "acc_bias_rw"),
         ("imu", "gyro_bias_rw", "imu", "gyro_bias_rw"),
         ("imu", "acc_bias_tau_s", "imu", "acc_bias_tau_s"),
         ("pose", "sigma_r_m", "mocap", "pos_noise_m"),
         ("pose", "sigma_q_rad", "mocap", "att_noise_rad")]


@pytest.mark.parametrize("vehicle", sorted(p.name for p in (ROOT / "params" / "vehicles").glob("*.yaml")))
def test_the_filter_models_the_simulated_sensors(vehicle):
    doc = yaml.safe_load((ROOT / "params" / "vehicles" / vehicle).read_text())
    plant = doc["sim"]["ros__parameters"]["plant"]
    for es, ek, ss, sk in PAIRS:
        assert float(EST[es][ek]) == pytest.approx(float(plant[ss][sk])), \
            f"estimation.{es}.{ek} = {EST[es][ek]} but {vehicle} sim.plant.{ss}.{sk} = {plant[ss][sk]}"
