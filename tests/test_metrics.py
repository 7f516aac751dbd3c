"""TAP-Vid metrics: hand-computed cases and a cross-check against the official function."""

from __future__ import annotations

import ast
import os
import subprocess
from typing import Mapping

import numpy as np
import pytest

from bootstap.evaluation.metrics import THRESHOLDS, aggregate, compute_tapvid_metrics, format_table

TAPNET_MIRROR = os.environ.get("TAPNET_MIRROR", "/work/.mirror/google-deepmind+tapnet/repo")


def random_case(rng: np.random.Generator, b: int = 3, n: int = 16, t: int = 10):
    query_points = np.stack(
        [rng.integers(0, t, size=(b, n)), rng.uniform(0, 256, (b, n)), rng.uniform(0, 256, (b, n))], axis=-1
    ).astype(np.float32)
    gt_tracks = rng.uniform(0, 256, size=(b, n, t, 2)).astype(np.float32)
    gt_occluded = rng.random((b, n, t)) < 0.3
    # Offsets spanning every threshold, so each pts_within / jaccard is strictly between 0 and 1.
    scale = rng.choice([0.3, 1.5, 3.0, 6.0, 12.0, 30.0], size=(b, n, t, 1))
    pred_tracks = gt_tracks + scale * rng.normal(size=(b, n, t, 2)).astype(np.float32)
    pred_occluded = np.where(rng.random((b, n, t)) < 0.8, gt_occluded, ~gt_occluded)
    return query_points, gt_occluded, gt_tracks, pred_occluded, pred_tracks


def test_perfect_predictions_score_one():
    qp, occ, tracks, _, _ = random_case(np.random.default_rng(0))
    m = compute_tapvid_metrics(qp, occ, tracks, occ, tracks, "strided")
    assert m["average_jaccard"].shape == (3,)
    for key in ("average_jaccard", "occlusion_accuracy", "average_pts_within_thresh"):
        np.testing.assert_allclose(m[key], 1.0)


def test_all_occluded_predictions_zero_jaccard_but_positions_still_count():
    qp, occ, tracks, _, _ = random_case(np.random.default_rng(1))
    m = compute_tapvid_metrics(qp, occ, tracks, np.ones_like(occ), tracks, "first")
    for d in THRESHOLDS:
        np.testing.assert_array_equal(m[f"jaccard_{d}"], 0.0)
        np.testing.assert_allclose(m[f"pts_within_{d}"], 1.0)
    # OA is then the fraction of evaluated frames that are occluded in the ground truth.
    evaluated = np.arange(10)[None, None, :] > np.round(qp[..., 0])[..., None]
    np.testing.assert_allclose(m["occlusion_accuracy"], (occ & evaluated).sum((1, 2)) / evaluated.sum((1, 2)))


def test_fixed_offsets_respect_strict_thresholds():
    qp, occ, tracks, _, _ = random_case(np.random.default_rng(2))
    tracks = np.round(tracks)  # so that tracks + 4 is exactly 4 px away in float32
    m3 = compute_tapvid_metrics(qp, occ, tracks, occ, tracks + np.float32([3.0, 0.0]), "strided")
    m4 = compute_tapvid_metrics(qp, occ, tracks, occ, tracks + np.float32([0.0, 4.0]), "strided")
    for d in THRESHOLDS:
        expect3 = 1.0 if d > 3 else 0.0
        np.testing.assert_allclose(m3[f"pts_within_{d}"], expect3)
        np.testing.assert_allclose(m3[f"jaccard_{d}"], expect3)
        expect4 = 1.0 if d > 4 else 0.0  # a distance of exactly 4 is not within 4
        np.testing.assert_allclose(m4[f"pts_within_{d}"], expect4)
    np.testing.assert_allclose(m3["average_jaccard"], 3 / 5)
    np.testing.assert_allclose(m3["occlusion_accuracy"], 1.0)


def hand_case():
    """1 video, 2 queries, 5 frames; counts worked out by hand in the tests below."""
    t = 5
    qp = np.array([[[0, 10.0, 10.0], [2, 38.0, 40.0]]], dtype=np.float32)
    gt = np.zeros((1, 2, t, 2), np.float32)
    gt[0, 0] = np.stack([10.0 + np.arange(t), np.full(t, 10.0)], axis=1)
    gt[0, 1] = np.stack([np.full(t, 40.0), 40.0 - np.arange(t)], axis=1)
    gt_occ = np.zeros((1, 2, t), bool)
    gt_occ[0, 1, [0, 1, 4]] = True  # query 1: visible only at frames 2 and 3
    pred = gt.copy()
    pred[0, 0, 3, 0] += 3.0  # 3 px off
    pred[0, 0, 4, 0] += 20.0  # 20 px off
    pred[0, 1, 2] += 50.0  # far off at its own query frame: never evaluated
    pred_occ = np.zeros((1, 2, t), bool)
    pred_occ[0, 1, 0] = True  # right (gt occluded); frame 1 wrong (predicted visible)
    pred_occ[0, 1, 2] = True  # at the query frame: never evaluated
    pred_occ[0, 1, 3] = True  # wrong: gt visible
    # frame 4 of query 1: predicted visible, gt occluded -> a false positive where evaluated
    return qp, gt_occ, gt, pred_occ, pred


def test_hand_computed_first_mode():
    m = compute_tapvid_metrics(*hand_case(), "first")
    # Evaluated: query 0 frames 1-4, query 1 frames 3-4 (6 frames); gt visible there: 5.
    np.testing.assert_allclose(m["occlusion_accuracy"], [4 / 6])
    for d, within in zip(THRESHOLDS, [3, 3, 4, 4, 4]):
        np.testing.assert_allclose(m[f"pts_within_{d}"], [within / 5])
    # TP / (gt visible + FP): δ<=2: TP 2, FP 3 (q0 f3, q0 f4, q1 f4); δ>=4: TP 3, FP 2.
    for d, jac in zip(THRESHOLDS, [2 / 8, 2 / 8, 3 / 7, 3 / 7, 3 / 7]):
        np.testing.assert_allclose(m[f"jaccard_{d}"], [jac])
    np.testing.assert_allclose(m["average_jaccard"], [(2 * 2 / 8 + 3 * 3 / 7) / 5])
    np.testing.assert_allclose(m["average_pts_within_thresh"], [0.72])


def test_hand_computed_strided_mode():
    m = compute_tapvid_metrics(*hand_case(), "strided")
    # Query 1 now also counts frames 0 and 1 (before its query): 8 frames, 5 of them correct.
    np.testing.assert_allclose(m["occlusion_accuracy"], [5 / 8])
    for d, within in zip(THRESHOLDS, [3, 3, 4, 4, 4]):
        np.testing.assert_allclose(m[f"pts_within_{d}"], [within / 5])
    # One more false positive (query 1, frame 1).
    for d, jac in zip(THRESHOLDS, [2 / 9, 2 / 9, 3 / 8, 3 / 8, 3 / 8]):
        np.testing.assert_allclose(m[f"jaccard_{d}"], [jac])


def test_trackwise_metrics_per_track():
    m = compute_tapvid_metrics(*hand_case(), "first", get_trackwise_metrics=True)
    assert m["occlusion_accuracy"].shape == (1, 2)
    np.testing.assert_allclose(m["occlusion_accuracy"], [[1.0, 0.0]])
    np.testing.assert_allclose(m["pts_within_4"], [[3 / 4, 1.0]])
    np.testing.assert_allclose(m["jaccard_4"], [[3 / 5, 0.0]])  # q0: TP 3, FP 1; q1: TP 0, FP 1


def test_query_frame_outside_clip_is_rejected():
    qp, occ, tracks, pocc, ptracks = hand_case()
    qp = qp.copy()
    qp[0, 1, 0] = -1  # numpy would silently read the last row of the frame table
    with pytest.raises(ValueError, match="query frames"):
        compute_tapvid_metrics(qp, occ, tracks, pocc, ptracks, "first")
    with pytest.raises(ValueError, match="query mode"):
        compute_tapvid_metrics(*hand_case(), "last")


def test_aggregate_means_over_videos_and_format_table():
    per_video = [
        {"average_jaccard": np.array([0.2, 0.6]), "occlusion_accuracy": np.array([0.9, 0.7])},
        {"average_jaccard": np.array([np.nan]), "occlusion_accuracy": np.array([0.8]), "source": "x"},
    ]
    agg = aggregate(per_video)
    assert agg["average_jaccard"] == pytest.approx(0.4)  # the NaN video is left out of AJ only
    assert agg["occlusion_accuracy"] == pytest.approx(0.8)
    assert agg["num_videos"] == 3
    table = format_table({"static": agg, "lk": {"average_jaccard": 0.123, "occlusion_accuracy": 1.0}})
    lines = table.splitlines()
    assert lines[0].split()[:3] == ["method", "AJ", "OA"]
    assert lines[2].split()[:3] == ["static", "40.0", "80.0"]
    assert lines[3].split()[:3] == ["lk", "12.3", "100.0"]


def load_official() -> object:
    """The official compute_tapvid_metrics, exec'd alone from the tapnet mirror (never copied here)."""
    try:
        source = subprocess.run(
            ["git", "-C", TAPNET_MIRROR, "show", "HEAD:tapnet/tapvid/evaluation_datasets.py"],
            check=True, capture_output=True, text=True, timeout=30,
        ).stdout
        tree = ast.parse(source)
        node = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "compute_tapvid_metrics")
        namespace = {"np": np, "Mapping": Mapping}
        exec(compile(ast.Module(body=[node], type_ignores=[]), "official_compute_tapvid_metrics", "exec"), namespace)
        return namespace["compute_tapvid_metrics"]
    except Exception as exc:  # noqa: BLE001 - any failure means "no reference available"
        pytest.skip(f"official tapnet metrics unavailable: {exc}")


@pytest.mark.parametrize("query_mode", ["first", "strided"])
@pytest.mark.parametrize("trackwise", [False, True])
def test_matches_official_function_on_random_inputs(query_mode: str, trackwise: bool):
    official = load_official()
    for seed in range(4):
        args = random_case(np.random.default_rng(100 + seed), b=4, n=24, t=12)
        ours = compute_tapvid_metrics(*args, query_mode, get_trackwise_metrics=trackwise)
        with np.errstate(divide="ignore", invalid="ignore"):
            ref = official(*args, query_mode, get_trackwise_metrics=trackwise)
        assert set(ours) == set(ref)
        for key in ref:
            assert ours[key].shape == ref[key].shape, key
            np.testing.assert_allclose(ours[key], ref[key], rtol=0, atol=1e-12, equal_nan=True, err_msg=key)
        # The cases are informative: values strictly between 0 and 1 somewhere.
        assert 0.05 < np.nanmean(ours["average_jaccard"]) < 0.95
