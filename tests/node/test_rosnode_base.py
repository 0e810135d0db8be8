"""SafemavNode: schema parameters become ROS parameters; bad values stop the node; diagnostics flow."""
from dataclasses import dataclass

import pytest
from diagnostic_msgs.msg import DiagnosticArray

from safemav.common import params as P
from safemav.common.params import param, section
from safemav.common.rosnode import SafemavNode
from safemav.common.vehicle import Vehicle


@dataclass(frozen=True)
class DemoParams:
    vehicle: Vehicle = section(Vehicle)
    rate_hz: float = param(100.0, gt=0, hi=1000)


class DemoNode(SafemavNode):
    schema = DemoParams


def test_schema_values_reach_the_node_and_ros_parameters(ros):
    n = ros.add(DemoNode("demo", overrides={"vehicle.mass_kg": 2, "rate_hz": 50.0}, context=ros.context))
    assert n.p.vehicle.mass_kg == 2.0 and n.p.rate_hz == 50.0
    assert n.get_parameter("vehicle.propulsion.k_T_pos").value == pytest.approx(9.7408e-6)


def test_bad_value_raises_one_line_error(ros):
    with pytest.raises(P.ParamError) as e:
        DemoNode("bad", overrides={"rate_hz": -3.0}, context=ros.context)
    assert "rate_hz = -3.0" in str(e.value) and "\n" not in str(e.value)


def test_diagnostics_are_published(ros):
    n = ros.add(DemoNode("diag", context=ros.context))
    got = []
    probe = ros.node("probe")
    probe.create_subscription(DiagnosticArray, "/diagnostics", got.append, 10)
    n.diag.count("rejected_inputs", 3)
    assert ros.spin_until(lambda: any(s.name == "diag" and any(kv.key == "rejected_inputs" and kv.value == "3"
                                                                for kv in s.values)
                                      for m in got for s in m.status), timeout=5)


def test_stamps_round_trip_across_second_boundaries():
    from safemav.common.rosnode import s_to_stamp, stamp_to_s
    for t in (0.0, 2.9999999997, 3.0, 12.345678901, 1e5 + 0.9999999999):
        st = s_to_stamp(t)
        assert 0 <= st.nanosec < 1_000_000_000
        assert abs(stamp_to_s(st) - t) < 1e-9
