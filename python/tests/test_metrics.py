"""madiff.metrics against the repository's golden reference values and madiff eval's rules."""

from __future__ import annotations

import json

import numpy as np
import pytest

import madiff
from conftest import REPO

GOLDEN = json.loads((REPO / "golden" / "metrics_small.json").read_text())


@pytest.mark.parametrize("case", range(len(GOLDEN["displacement"])))
def test_displacement_matches_the_golden_values(case: int) -> None:
    c = GOLDEN["displacement"][case]
    pred, gt = np.array(c["pred"]), np.array(c["gt"])
    ade, fde = madiff.metrics.ade_fde(pred, gt, protocol="ek")
    assert ade == pytest.approx(c["ADE"], abs=1e-6)
    assert fde == pytest.approx(c["FDE"], abs=1e-6)
    assert madiff.metrics.wde(pred, gt) == pytest.approx(c["WDE"], abs=1e-6)


@pytest.mark.parametrize("case", range(len(GOLDEN["hotspot"])))
def test_hotspot_scores_match_the_golden_values_from_points_and_maps(case: int) -> None:
    c = GOLDEN["hotspot"][case]
    from_points = madiff.metrics.hotspot_scores(np.array(c["pred_points"]), np.array(c["gt_points"]))
    from_maps = madiff.metrics.hotspot_scores(np.array(c["pred_heatmap"]), np.array(c["gt_heatmap"]))
    for scores in (from_points, from_maps):
        for name in ("SIM", "AUC_J", "NSS"):
            assert scores[name] == pytest.approx(c[name], abs=1e-5), name
    assert madiff.metrics.sim(np.array(c["pred_points"]), np.array(c["gt_points"])) == from_points["SIM"]
    assert madiff.metrics.auc_j(np.array(c["pred_points"]), np.array(c["gt_points"])) == from_points["AUC_J"]
    assert madiff.metrics.nss(np.array(c["pred_points"]), np.array(c["gt_points"])) == from_points["NSS"]
    pred_map = madiff.metrics.heatmap(np.array(c["pred_points"]))
    assert pred_map.shape == (32, 32) and pred_map.dtype == np.float32
    np.testing.assert_allclose(pred_map, np.array(c["pred_heatmap"]), atol=1e-5)
    np.testing.assert_allclose(madiff.metrics.heatmap(np.array(c["gt_points"]), sigma=0), np.array(c["gt_heatmap"]), atol=1e-5)


def test_reductions_compat_flags_and_batches() -> None:
    pred = np.array([[[0.3, 0.4], [0.6, 0.8]], [[0.0, 0.1], [0.0, 0.2]]])  # K = 2, F = 2
    truth = np.zeros((2, 2))
    assert madiff.metrics.ade_fde(pred, truth) == pytest.approx((0.45, 0.6))
    assert madiff.metrics.ade_fde(pred, truth, reduction="best_of_k") == pytest.approx((0.15, 0.2))
    t = np.full((2, 2), 0.05)
    ade, fde = madiff.metrics.ade_fde(pred, t, protocol="ek")
    assert madiff.metrics.ade_fde(pred, t, protocol="ek", compat=["oct-swap"]) == (fde, ade)
    # N clips: the mean of the per-clip values; one sample per clip from (N, F, 2).
    batch = madiff.metrics.ade_fde(np.stack([pred, pred]), np.stack([truth, truth]))
    assert batch == pytest.approx((0.45, 0.6))
    # (N, F, 2): one sample per clip (sample 0: errors 0.5 and 1.0).
    assert madiff.metrics.ade_fde(pred[:1], truth[None]) == pytest.approx((0.75, 1.0))
    # usst-concat over clips of unequal errors differs from the per-clip mean.
    two = np.stack([pred, pred * 2])
    plain = madiff.metrics.ade_fde(two, np.zeros((2, 2, 2)))
    concat = madiff.metrics.ade_fde(two, np.zeros((2, 2, 2)), compat=["usst-concat"])
    assert plain[0] == pytest.approx(concat[0]) and plain[1] != pytest.approx(concat[1])
    # Invalid points do not count under the EK protocol.
    masked = madiff.metrics.ade_fde(pred, t, protocol="ek", valid=[True, False])
    assert masked[0] != pytest.approx(ade)


def test_bad_arguments_raise_invalid_input() -> None:
    pred, truth = np.zeros((3, 4, 2)), np.zeros((4, 2))
    with pytest.raises(madiff.InvalidInputError, match="reduction"):
        madiff.metrics.ade_fde(pred, truth, reduction="median")
    with pytest.raises(madiff.InvalidInputError, match="protocol"):
        madiff.metrics.ade_fde(pred, truth, protocol="h2o")
    with pytest.raises(madiff.InvalidInputError, match="compat: nope: expected oct-swap or usst-concat"):
        madiff.metrics.ade_fde(pred, truth, compat=["nope"])
    with pytest.raises(madiff.InvalidInputError, match="truth"):
        madiff.metrics.ade_fde(pred, np.zeros((5, 2)))
    with pytest.raises(madiff.InvalidInputError, match="pred"):
        madiff.metrics.ade_fde(np.zeros((1, 2, 3, 4, 2)), truth)
    bad = pred.copy()
    bad[0, 0, 0] = np.inf
    with pytest.raises(madiff.InvalidInputError, match="pred.*non-finite"):
        madiff.metrics.ade_fde(bad, truth)
    with pytest.raises(madiff.InvalidInputError, match="valid"):
        madiff.metrics.ade_fde(pred, truth, valid=[True])
    with pytest.raises(madiff.InvalidInputError, match=r"\(32, 32\) map or \(M, 2\) points"):
        madiff.metrics.sim(np.zeros((4, 3)), np.zeros((2, 2)))
    with pytest.raises(madiff.InvalidInputError, match="points"):
        madiff.metrics.heatmap(np.zeros((3,)))
