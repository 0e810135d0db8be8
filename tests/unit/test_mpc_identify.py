"""Grey-box identification of eq 3.3/3.4/3.26 coefficients from (synthetic) flight data."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from safemav.common.params import build, read_file
from safemav.mpc import identify as idf
from safemav.mpc.core import LinearMpc
from safemav.mpc.params import MpcParams

TRUE = dict(dataclasses.asdict(MpcParams().coeffs))
TRUE.update(c_x=0.23, c_y=0.12, c_z=0.31, b_theta_theta=49.0, b_theta_dtheta=9.8, b_theta_r=47.0,
            b_phi_phi=81.0, b_phi_dphi=12.6, b_phi_r=83.0)


@pytest.fixture(scope="module")
def flight():
    return idf.synthetic_flight(TRUE, duration_s=60.0, dt=0.01, seed=11)


@pytest.fixture(scope="module")
def ident(flight):
    return idf.identify(flight)


def test_recovers_known_coefficients_from_noisy_data(ident):
    p = ident.params()
    for k in ("c_x", "c_y", "c_z"):
        assert p[f"coeffs.{k}"] == pytest.approx(TRUE[k], rel=0.08, abs=0.01), k
    for k in ("b_theta_theta", "b_theta_dtheta", "b_theta_r", "b_phi_phi", "b_phi_dphi", "b_phi_r"):
        assert p[f"coeffs.{k}"] == pytest.approx(TRUE[k], rel=0.05), k
    # held-out validation quality of the (correct-order) models
    for k in ("theta2", "phi2", "x", "y", "z"):
        assert ident.fits[k].fit_val > 85.0 and ident.fits[k].vaf_val > 97.0, k
    # the first-order AABM model fits worse than the true second-order structure, but sensibly
    assert 40.0 < ident.fits["theta1"].fit_val < ident.fits["theta2"].fit_val
    # first order: unit-ish DC gain, time constant between the second-order rise and settling
    c1 = ident.fits["theta1"].coeffs
    assert 0.7 < c1["b_r"] / c1["b_a"] < 1.3 and 2.0 < c1["b_a"] < 15.0


def test_metrics():
    y = np.sin(np.linspace(0, 10, 200))
    assert idf.nrmse_fit(y, y) == pytest.approx(100.0)
    assert idf.vaf(y, y) == pytest.approx(100.0)
    assert idf.nrmse_fit(y, np.full_like(y, y.mean())) == pytest.approx(0.0, abs=1e-9)


def test_cli_writes_yaml_that_the_mpc_loads(flight, tmp_path):
    npz = tmp_path / "flight.npz"
    np.savez(npz, **flight)
    out = tmp_path / "mpc_model.yaml"
    assert idf.main([str(npz), "-o", str(out)]) == 0
    doc = yaml.safe_load(out.read_text())
    assert "mpc" in doc and "coeffs" in doc["mpc"]["ros__parameters"]
    p = build(MpcParams, read_file(out, "mpc"))
    assert p.coeffs.c_x == pytest.approx(TRUE["c_x"], rel=0.08)
    LinearMpc(p)   # builds the QPs with the identified model
    # CSV input with the documented columns
    csv = tmp_path / "flight.csv"
    cols = ["t", "theta_cmd", "phi_cmd", "theta", "phi", "vx", "vy", "vz", "az_cmd"]
    arr = np.column_stack([flight["t"], flight["theta_cmd"], flight["phi_cmd"], flight["theta"],
                           flight["phi"], flight["v_N"], flight["az_cmd"]])
    np.savetxt(csv, arr, delimiter=",", header=",".join(cols), comments="")
    assert idf.main([str(csv)]) == 0
    # bad input: one line of error, exit code 2
    bad = tmp_path / "bad.npz"
    np.savez(bad, t=np.arange(10.0))
    assert idf.main([str(bad)]) == 2


def test_world_frame_velocity_with_yaw_is_rotated(flight):
    yaw = np.full(len(flight["t"]), 0.9)
    c, s = np.cos(yaw), np.sin(yaw)
    vN = flight["v_N"]
    vW = np.stack([c * vN[:, 0] - s * vN[:, 1], s * vN[:, 0] + c * vN[:, 1], vN[:, 2]], axis=1)
    sig = {k: v for k, v in flight.items() if k != "v_N"}
    sig.update(v_W=vW, yaw=yaw)
    p = idf.identify(sig).params()
    assert p["coeffs.c_x"] == pytest.approx(TRUE["c_x"], rel=0.08, abs=0.01)
    assert p["coeffs.c_y"] == pytest.approx(TRUE["c_y"], rel=0.08, abs=0.01)


def test_hover_thrust_line_fig_3_4(flight, tmp_path):
    """Battery sags 16.6 -> 14.2 V during the flight; the hover command follows a + b V."""
    n = len(flight["t"])
    rng = np.random.default_rng(3)
    V = np.linspace(16.6, 14.2, n) + rng.normal(0, 0.02, n)
    a_true, b_true = 1.2, -0.043
    thrust = a_true + b_true * V + 0.03 * flight["az_cmd"] + rng.normal(0, 0.003, n)
    sig = dict(flight, voltage=V, thrust_cmd=thrust)
    ident = idf.identify(sig)
    h = ident.fits["hover"]
    assert h.coeffs["hover_b"] == pytest.approx(b_true, rel=0.15)
    assert h.coeffs["hover_a"] + h.coeffs["hover_b"] * 15.0 == pytest.approx(a_true + b_true * 15.0, abs=0.005)
    out = tmp_path / "m.yaml"
    out.write_text(idf.to_yaml(ident))
    build(MpcParams, read_file(out, "mpc"))                 # the MPC's section loads (it has no hover line)
    from safemav.mavlink.core import MavlinkParams
    p = build(MavlinkParams, read_file(out, "mavlink"))     # the link's thrust command model gets it
    assert p.thrust.mode == "linear_hover"
    assert p.thrust.hover_b == pytest.approx(h.coeffs["hover_b"], rel=1e-5)
