"""Graph ``links``: one --set reaches every node that must agree on the value (sim_landing)."""
from safemav_tools.launch import link_sets, load_graph, resolve


def test_link_sets_copies_the_value_to_the_linked_keys():
    links = {"target.speed": ["sim.platform.speed"]}
    assert link_sets(links, ["target.speed=5.7", "sim.seed=3"]) == ["target.speed=5.7", "sim.seed=3",
                                                                    "sim.platform.speed=5.7"]
    assert link_sets({}, ["target.speed=5.7"]) == ["target.speed=5.7"]


def test_sim_landing_speed_reaches_the_camera_and_the_platform_contact():
    procs = resolve(load_graph("sim_landing"), ["missions/landing.yaml"],
                    ["target.speed=4.6", "target.arrive_s=30", "target.vehicle.weave_m=1.0"])
    nodes = {n.name: n.overrides for p in procs for n in p.nodes}
    assert nodes["target"]["speed"] == 4.6 and nodes["sim"]["platform.speed"] == 4.6
    assert nodes["target"]["arrive_s"] == 30 and nodes["sim"]["platform.arrive_s"] == 30
    assert nodes["sim"]["platform.vehicle.weave_m"] == 1.0
    assert nodes["sim"]["platform.enabled"] is True and nodes["mission"]["mission"] == "landing"
    # the deck geometry both read is the same
    for k in ("lobe_m", "speed_var_mps", "weave_m", "height_m"):
        assert nodes["target"].get(f"vehicle.{k}", None) == nodes["sim"].get(f"platform.vehicle.{k}", None)
