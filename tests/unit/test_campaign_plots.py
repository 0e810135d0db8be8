"""The fault campaign's box plots are drawn from its rows (they crashed on the pinned matplotlib)."""
from safemav_tools.campaign import _boxplots


def test_fault_campaign_boxplots_are_written(tmp_path):
    rows = [{"scenario": sc, "detection_delay_s": d, "altitude_loss_m": a}
            for sc, d, a in (("motor_failure_hover", 0.09, 0.08), ("motor_failure_hover", 0.13, None),
                             ("motor_failure_square", 0.07, 0.05))]
    p = _boxplots(rows, tmp_path)
    assert p.exists() and p.stat().st_size > 1000
