"""TAP-Vid metrics (method.md §F.1): occlusion accuracy, < δ fractions, Jaccard, their averages.

`compute_tapvid_metrics` has the signature, conventions and numbers of the official
`tapnet.tapvid.evaluation_datasets.compute_tapvid_metrics` (tapnet c2cbab81):

- query_points [b, n, 3]: only the frame index (column 0) is read, so the official (t, y, x)
  and this project's (t, x, y) records both pass as they are; tracks [b, n, T, 2] are (x, y);
  occluded [b, n, T] bool; all in raster pixels of the (256×256) evaluation frame (method.md §B);
- 'first' evaluates the frames strictly after round(t_q), 'strided' every frame except it;
- a prediction is within δ when its squared distance is < δ² (strict);
- values are per video ([b]) or per track ([b, n]); a video (or track) with nothing to count
  gives NaN, as 0/0 does in the official code, but without the RuntimeWarning.

Only inputs the official code would misread are rejected: a query frame outside [0, T) (numpy
would wrap a negative index silently) and shape mismatches.
"""

from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

THRESHOLDS = (1, 2, 4, 8, 16)
QUERY_MODES = ("first", "strided")

# Display order and short names used by `format_table`; all are fractions, shown ×100.
_COLUMNS = (
    ("average_jaccard", "AJ"),
    ("average_pts_within_thresh", "<δavg"),
    ("occlusion_accuracy", "OA"),
    *((f"jaccard_{d}", f"J{d}") for d in THRESHOLDS),
    *((f"pts_within_{d}", f"<{d}") for d in THRESHOLDS),
)


def evaluation_mask(query_points: np.ndarray, num_frames: int, query_mode: str) -> np.ndarray:
    """Frames that count for each query: bool [..., n, T] (method.md §F.1)."""
    if query_mode not in QUERY_MODES:
        raise ValueError(f"Unknown query mode {query_mode!r}; expected one of {QUERY_MODES}")
    query_frame = np.round(np.asarray(query_points)[..., 0]).astype(np.int64)
    if query_frame.size and (query_frame.min() < 0 or query_frame.max() >= num_frames):
        raise ValueError(
            f"query frames must lie in [0, {num_frames}), got [{query_frame.min()}, {query_frame.max()}]"
        )
    frames = np.arange(num_frames)
    if query_mode == "first":
        return frames > query_frame[..., None]
    return frames != query_frame[..., None]


def compute_tapvid_metrics(
    query_points: np.ndarray,
    gt_occluded: np.ndarray,
    gt_tracks: np.ndarray,
    pred_occluded: np.ndarray,
    pred_tracks: np.ndarray,
    query_mode: str,
    get_trackwise_metrics: bool = False,
) -> dict[str, np.ndarray]:
    """TAP-Vid metrics per video ([b]) or, with `get_trackwise_metrics`, per track ([b, n]).

    Occlusion arrays are booleans (0/1 floats are accepted and read as booleans).
    Keys: occlusion_accuracy, pts_within_{1,2,4,8,16}, jaccard_{1,2,4,8,16},
    average_pts_within_thresh, average_jaccard.
    """
    gt_tracks = np.asarray(gt_tracks)
    pred_tracks = np.asarray(pred_tracks)
    gt_vis = ~np.asarray(gt_occluded).astype(bool)
    pred_vis = ~np.asarray(pred_occluded).astype(bool)
    if gt_tracks.ndim != 4 or gt_tracks.shape[-1] != 2:
        raise ValueError(f"gt_tracks must be [b, n, T, 2], got {gt_tracks.shape}")
    b, n, t = gt_tracks.shape[:3]
    for name, arr, shape in (
        ("query_points", np.asarray(query_points), (b, n, 3)),
        ("pred_tracks", pred_tracks, (b, n, t, 2)),
        ("gt_occluded", gt_vis, (b, n, t)),
        ("pred_occluded", pred_vis, (b, n, t)),
    ):
        if arr.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")

    evaluated = evaluation_mask(query_points, t, query_mode)
    axes = (2,) if get_trackwise_metrics else (1, 2)

    def count(mask: np.ndarray) -> np.ndarray:
        return np.sum(mask & evaluated, axis=axes)

    out: dict[str, np.ndarray] = {}
    with np.errstate(divide="ignore", invalid="ignore"):
        out["occlusion_accuracy"] = count(gt_vis == pred_vis) / count(np.ones_like(gt_vis))
        sq_dist = np.sum(np.square(pred_tracks - gt_tracks), axis=-1)
        n_gt_visible = count(gt_vis)
        for d in THRESHOLDS:
            within = sq_dist < d * d
            out[f"pts_within_{d}"] = count(within & gt_vis) / n_gt_visible
            true_pos = count(within & gt_vis & pred_vis)
            false_pos = count(pred_vis & ~(gt_vis & within))
            out[f"jaccard_{d}"] = true_pos / (n_gt_visible + false_pos)
    out["average_jaccard"] = np.mean([out[f"jaccard_{d}"] for d in THRESHOLDS], axis=0)
    out["average_pts_within_thresh"] = np.mean([out[f"pts_within_{d}"] for d in THRESHOLDS], axis=0)
    return out


def aggregate(per_video_list: Iterable[Mapping[str, np.ndarray | float]]) -> dict[str, float]:
    """Benchmark numbers: the mean over videos of every metric (method.md §F.1).

    Each item is a `compute_tapvid_metrics` result (arrays of shape [b]) or a dict of scalars;
    every video counts once. Videos where a metric is NaN (nothing to count) are left out of
    that metric's mean, where the official notebooks' plain mean would turn it into NaN;
    `num_videos` is the number of videos seen.
    """
    values: dict[str, list[np.ndarray]] = {}
    for item in per_video_list:
        for key, value in item.items():
            arr = np.asarray(value)
            if key == "num_videos" or arr.dtype.kind not in "biuf":
                continue  # names, sources and counts are not averaged
            values.setdefault(key, []).append(arr.astype(np.float64).reshape(-1))
    if not values:
        raise ValueError("aggregate() needs at least one metrics dict")
    out: dict[str, float] = {}
    for key, arrs in values.items():
        flat = np.concatenate(arrs)
        finite = flat[np.isfinite(flat)]
        out[key] = float(finite.mean()) if finite.size else float("nan")
    out["num_videos"] = int(max(np.concatenate(a).size for a in values.values()))
    return out


def render_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """Plain fixed-width table: first column left-aligned, the rest right-aligned."""
    cells = [list(header)] + [list(r) for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(header))]

    def line(row: Sequence[str]) -> str:
        parts = [row[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(row[1:], widths[1:])]
        return "  ".join(parts).rstrip()

    rule = "-" * len(line(header))
    return "\n".join([line(header), rule] + [line(r) for r in cells[1:]])


def format_table(metrics: Mapping[str, float] | Mapping[str, Mapping[str, float]]) -> str:
    """A readable table of TAP-Vid numbers, ×100, one decimal.

    `metrics` is one result (`aggregate` output, or a single-video dict) or a mapping
    row name -> result, e.g. {"static": ..., "lucas-kanade": ...}.
    """
    if any(isinstance(v, Mapping) for v in metrics.values()):
        rows = {str(k): v for k, v in metrics.items() if isinstance(v, Mapping)}
    else:
        rows = {"": metrics}
    present = [(k, h) for k, h in _COLUMNS if any(k in r for r in rows.values())]
    if not present:
        raise ValueError(f"no TAP-Vid metric in {sorted(next(iter(rows.values())))}")

    def cell(row: Mapping[str, float], key: str) -> str:
        if key not in row:
            return "-"
        value = float(np.mean(row[key]))
        return "nan" if not np.isfinite(value) else f"{100.0 * value:.1f}"

    header = ["method"] + [h for _, h in present]
    if any("num_videos" in r for r in rows.values()):
        header.append("videos")
    body = []
    for name, row in rows.items():
        line = [name] + [cell(row, k) for k, _ in present]
        if len(header) > len(present) + 1:
            line.append(str(row.get("num_videos", "-")))
        body.append(line)
    return render_table(header, body)
