"""Issue 20: every onboard core loads the shipped parameter files through its node's schema without ROS.

The schemas of what params/controllers/*.yaml hold (``rate_hz``, ``recovery.*`` beside the core's own
fields) live in each capability's pure ``params`` module, so that a harness, a campaign or another
plant builds the controllers from the files the vehicle flies with. Checked in a fresh interpreter:
nothing on the way imports rclpy or a message package.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = r"""
import json, sys
sys.path.insert(0, sys.argv[1] + "/nodes")
from safemav.common import params as P
from safemav.allocation.params import AllocationNodeParams
from safemav.estimation.params import EstimationNodeParams
from safemav.fault.params import FaultNodeParams
from safemav.mpc.params import MpcNodeParams
from safemav.nmpc.params import NmpcNodeParams
root = sys.argv[1] + "/params/"
veh = root + "vehicles/hex_bidir.yaml"
out = {}
for cls, f, node in ((NmpcNodeParams, "nmpc", "nmpc"), (AllocationNodeParams, "allocation", "allocation"),
                     (FaultNodeParams, "fault", "fault"), (EstimationNodeParams, "estimation", "estimation"),
                     (MpcNodeParams, "mpc", "mpc")):
    p = P.load(cls, [veh, root + "controllers/" + f + ".yaml"], node)
    out[node] = {"mass_kg": p.vehicle.mass_kg if hasattr(p, "vehicle") else None,
                 "recovery": getattr(getattr(p, "recovery", None), "enabled", None),
                 "rate_hz": getattr(p, "rate_hz", None)}
out["ros_modules"] = sorted(m for m in sys.modules if m.split(".")[0] in ("rclpy", "rosidl_runtime_py", "nav_msgs",
                                                                           "sensor_msgs", "safemav_interfaces"))
print(json.dumps(out))
"""


def test_every_onboard_core_loads_the_shipped_files_without_ros():
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(ROOT)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out.pop("ros_modules") == []
    assert set(out) == {"nmpc", "allocation", "fault", "estimation", "mpc"}
    assert out["nmpc"]["rate_hz"] == 100.0 and out["nmpc"]["recovery"] is True      # the node's fields, loaded
    assert out["allocation"]["recovery"] is True
    assert all(v["mass_kg"] and v["mass_kg"] > 1.0 for k, v in out.items() if v["mass_kg"] is not None)


def test_the_node_modules_keep_the_schemas_they_declare():
    """The nodes declare the same schema objects (ros2 run, the launcher and the harnesses agree)."""
    from safemav.allocation import node as an, params as ap
    from safemav.fault import node as fn, params as fp
    from safemav.nmpc import node as nn, params as np_
    assert nn.NmpcNode.schema is np_.NmpcNodeParams
    assert an.AllocationNode.schema is ap.AllocationNodeParams and an.with_idle is ap.with_idle
    assert fn.FaultNode.schema is fp.FaultNodeParams
