"""The step scenario's predictions plot (thesis Fig 4.12-4.13): the NMPC's predicted paths are
regrouped per publication, thinned to one per interval around the jump, and drawn."""
import numpy as np

from safemav_tools import evaluate as E


def _pred(stamps, n=5):
    rows = []
    for ts in stamps:
        for k in range(n):
            rows.append((ts, ts + 0.1 * k, ts + k, 0.0, 1.0, 0.1 * k))
    return np.array(rows)


def test_paths_are_regrouped_per_publication_and_thinned():
    pred = _pred(np.round(np.arange(0.0, 3.0, 0.1), 3))
    paths = E.prediction_paths(pred, 1.0, 2.0, every_s=0.2)
    starts = [p[0, 0] for p in paths]
    assert np.allclose(starts, [1.0, 1.2, 1.4, 1.6, 1.8, 2.0])
    assert all(len(p) == 5 for p in paths)
    assert np.allclose(paths[0][:, 1], 1.0 + np.arange(5))       # x of each pose, in the order sent
    assert np.allclose(paths[0][:, 0], 1.0 + 0.1 * np.arange(5))  # predicted-for times


def test_predictions_plot_is_drawn_around_the_jump(tmp_path):
    t = np.arange(0.0, 10.0, 0.01)
    gt = np.zeros((len(t), 11))
    gt[:, 0], gt[:, 7] = t, 1.0
    gt[:, 1] = np.where(t < 5.0, 1.0, -1.0 + 2.0 * np.exp(-(t - 5.0)))
    ref = gt[::5, :8].copy()
    ref[:, 1] = np.where(ref[:, 0] < 5.0, 1.0, -1.0)
    ref[:, 2], ref[:, 3] = 0.0, np.where(ref[:, 0] < 5.0, 3.0, 1.0)
    ref[ref[:, 0] >= 5.0, 4:8] = [0.0, 0.0, 1.0, 0.0]                # yaw 180 deg
    series = {"gt": gt, "ref": ref, "pred": _pred(np.round(np.arange(0.0, 10.0, 0.1), 3))}
    sc = {"_name": "step", "step": {"goal": [-1.0, 0.0, 1.0, np.pi]}}
    assert E.step(series, sc)["step_time_s"] == 5.0
    paths = E.plot_predictions(series, sc, tmp_path)
    assert paths == [tmp_path / "predictions.png"] and paths[0].stat().st_size > 20_000
    # no predictions (an NMPC-less graph): no plot, no error
    assert E.plot_predictions(dict(series, pred=np.zeros((0, 1))), sc, tmp_path / "x") == []
