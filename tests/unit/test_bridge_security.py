"""Key generation, config rendering, message helpers and the ground-station text view."""
import json
import os
import re
import stat
import subprocess

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import MissionState, MotorHealth, SolverStats
from sensor_msgs.msg import Image

from safemav_bridge import gcs, msgs, security


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("keys")
    r = security.generate(d, sans=["IP:10.1.2.3"])
    assert r["created"]
    return d


def test_generated_material_is_private_and_signed_by_the_ca(keys):
    assert stat.S_IMODE(os.stat(keys).st_mode) == 0o700
    for n in security.SECRET_FILES:
        assert stat.S_IMODE(os.stat(keys / n).st_mode) == 0o600, n
    for role in security.ROLES:
        r = subprocess.run(["openssl", "verify", "-CAfile", str(keys / "ca.pem"), str(keys / f"{role}.pem")],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    txt = subprocess.run(["openssl", "x509", "-in", str(keys / "bridge.pem"), "-noout", "-text"],
                         capture_output=True, text=True).stdout
    assert "IP Address:10.1.2.3" in txt and "IP Address:127.0.0.1" in txt
    s = json.loads((keys / "secrets.json").read_text())
    assert len(bytes.fromhex(s["command_key"])) == 32
    users = dict(line.split(":") for line in (keys / "users.txt").read_text().split())
    assert users == s["users"] and len(set(users.values())) == 3


def test_generate_keeps_existing_keys_unless_forced(keys):
    before = (keys / "secrets.json").read_text()
    assert not security.generate(keys)["created"]
    assert (keys / "secrets.json").read_text() == before


def test_missing_keys_give_a_clear_error(tmp_path):
    with pytest.raises(security.KeysMissing) as e:
        security.load_secrets(tmp_path / "nope", "bridge")
    msg = str(e.value)
    assert "ca.pem" in msg and "safemav gcs keys" in msg and "\n" not in msg


def test_rendered_configs_parse_and_keep_security_on(keys):
    import zenoh
    b = security.bridge_config_text(keys, "mav1", "tls/127.0.0.1:7447")
    c = security.client_config_text(keys, "tls/127.0.0.1:7447")
    for text in (b, c):
        zenoh.Config.from_json5(text)        # raises on a malformed config
        assert not re.search(r"\$\{[A-Z_]+\}", text) and '"tls"' in text and "enable_mtls: true" in text
    assert 'default_permission: "deny"' in b and '"mav1/cmd/*"' in b
    assert json.loads((keys / "secrets.json").read_text())["users"]["gcs"] in c


def test_gcs_keys_cli_and_missing_keys_message(tmp_path, capsys):
    assert gcs.main(["keys", "--dir", str(tmp_path / "k")]) == 0
    assert (tmp_path / "k" / "gcs.pem").is_file()
    assert gcs.main(["--json", "--keys-dir", str(tmp_path / "none"), "--connect", "tls/127.0.0.1:9"]) == 2
    assert "safemav gcs keys" in capsys.readouterr().err


def test_to_dict_and_image_decimation():
    img = Image(height=4, width=6, encoding="rgb8", step=18)
    px = np.arange(4 * 18, dtype=np.uint8)
    img.data = px.tobytes()
    out = msgs.decode(msgs.decimate_image(msgs.encode(img), 2), "sensor_msgs/msg/Image")
    assert (out.height, out.width, out.step) == (2, 3, 9)
    want = px.reshape(4, 6, 3)[::2, ::2, :].ravel()
    assert np.array_equal(np.frombuffer(bytes(out.data), np.uint8), want)
    bad = Image(height=4, width=6, encoding="rgb8", step=18)
    bad.data = bytes(10)
    with pytest.raises(ValueError):
        msgs.decimate_image(msgs.encode(bad), 2)
    o = Odometry()
    o.pose.pose.position.x = float("nan")
    d = msgs.to_dict(o)
    assert d["pose"]["pose"]["position"]["x"] is None and len(d["pose"]["covariance"]) == 36
    json.dumps(d, allow_nan=False)
    assert msgs.to_dict(img)["data"] == {"len": 72}


def test_render_lines_shows_state_motors_solver_link():
    od = Odometry()
    od.pose.pose.position.z = 1.25
    od.pose.pose.orientation.w = 1.0
    mh = MotorHealth(health=[1.0, 1.0, 0.1, 1.0, 1.0, 1.0], health_lower=[0.9] * 6, health_upper=[1.05] * 6,
                     failed=[False, False, True, False, False, False], thrust_est_n=[3.0] * 6)
    st = SolverStats(solver="nmpc/rti-hpipm", solve_time_ms=5.5, deadline_ms=10.0, status="ok")
    latest = {"/odometry": {"msg": od, "t_rx": 99.0}, "/motor_health": {"msg": mh, "t_rx": 99.0},
              "/nmpc/stats": {"msg": st, "t_rx": 99.0},
              "/mission/state": {"msg": MissionState(state="Hold", armed=True), "t_rx": 99.0}}
    text = "\n".join(gcs.render_lines(latest, {"link": "ok", "heartbeat_age_s": 0.2, "commands_rejected": {"rule": 2}},
                                      {"/odometry": 20.0}, 100.0, "hold: ACCEPTED - ok"))
    assert "z   +1.250" in text and "state Hold" in text and "M3" in text and "FAILED" in text
    assert "5.50 /  10.0 ms" in text and "20.0 Hz" in text and "rejected 2" in text and "ACCEPTED" in text
    assert "no odometry yet" in "\n".join(gcs.render_lines({}, None, {}, 0.0))


def test_parse_goto():
    assert gcs.parse_goto("1 2 3") == [1.0, 2.0, 3.0, 0.0]
    assert gcs.parse_goto("1,2,3,90")[3] == pytest.approx(np.pi / 2)
    with pytest.raises(ValueError):
        gcs.parse_goto("1 2")


def test_observer_needs_no_command_key(keys, tmp_path):
    d = tmp_path / "obs"
    d.mkdir()
    for n in ("ca.pem", "observer.pem", "observer.key"):
        (d / n).write_bytes((keys / n).read_bytes())
    pw = json.loads((keys / "secrets.json").read_text())["users"]["observer"]
    (d / "secrets.json").write_text(json.dumps({"users": {"observer": pw}}))
    s = security.load_secrets(d, "observer")
    assert s["command_key"] is None and s["password"] == pw
    with pytest.raises(security.KeysMissing):
        security.load_secrets(d, "gcs")
