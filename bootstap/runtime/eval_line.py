"""The one-line evaluation summary printed during training.

    eval step 250 (8 labeled clips, ×100): AJ 4.1 (static 3.7, lk 18.6) | δavg 8.3 (static 7.8, lk 31.3) | ...
        ...; held-out (2 clips): equivariance 3.21 px | visibility agreement 91.2 % | cycle 1.20 px | ...

(one line). AJ, δavg and OA are shown ×100 as `bootstap eval` shows them, each with the reference trackers
scored on the same clips (`eval/labeled/<baseline>/*`, `eval.baselines`) next to it. The flat
metrics themselves (fractions) go unchanged to metrics.jsonl and TensorBoard.
"""

from __future__ import annotations

import math
from typing import Mapping

LABELED = "eval/labeled/"
UNLABELED = "eval/unlabeled/"
HEADLINE = (("average_jaccard", "AJ"), ("average_pts_within_thresh", "δavg"), ("occlusion_accuracy", "OA"))
UNLABELED_SHOWN = (("equivariance_median", "equivariance", "{:.2f} px", 1.0),
                   ("visibility_agreement", "visibility agreement", "{:.1f} %", 100.0),
                   ("cycle_median", "cycle", "{:.2f} px", 1.0),
                   ("jitter_median", "jitter", "{:.2f}", 1.0),
                   ("appearance_median", "appearance", "{:.1f}", 1.0))


def _num(value: float | None, fmt: str = "{:.1f}", scale: float = 100.0) -> str:
    if value is None or not math.isfinite(float(value)):
        return "nan"
    return fmt.format(scale * float(value))


def _baselines(metrics: Mapping[str, float]) -> list[str]:
    """Names with eval/labeled/<name>/average_jaccard, static first."""
    names = {k[len(LABELED):].split("/")[0] for k in metrics if k.startswith(LABELED) and k.count("/") == 3}
    return sorted(names, key=lambda n: (n != "static", n))


def format_eval_line(step: int, metrics: Mapping[str, float]) -> str:
    labeled = unlabeled = None
    if f"{LABELED}average_jaccard" in metrics:
        n = metrics.get(f"{LABELED}num_videos")
        clips = f"{int(n)} labeled clips, " if n is not None and math.isfinite(n) else ""
        cells = []
        for key, name in HEADLINE:
            refs = [f"{b} {_num(metrics[f'{LABELED}{b}/{key}'])}" for b in _baselines(metrics)
                    if f"{LABELED}{b}/{key}" in metrics]
            cells.append(f"{name} {_num(metrics.get(LABELED + key))}" + (f" ({', '.join(refs)})" if refs else ""))
        labeled = f"({clips}×100): " + " | ".join(cells)
    if any(k.startswith(UNLABELED) for k in metrics):
        n = metrics.get(f"{UNLABELED}num_clips")
        clips = f" ({int(n)} clips)" if n is not None and math.isfinite(n) else ""
        cells = [f"{name} {_num(metrics[UNLABELED + key], fmt, scale)}"
                 for key, name, fmt, scale in UNLABELED_SHOWN if UNLABELED + key in metrics]
        unlabeled = f"held-out{clips}: " + " | ".join(cells)
    if labeled and unlabeled:
        return f"eval step {step} {labeled}; {unlabeled}"
    if labeled or unlabeled:
        return f"eval step {step} {labeled}" if labeled else f"eval step {step}: {unlabeled}"
    return f"eval step {step}: " + " ".join(f"{k}={v:.4g}" for k, v in metrics.items())  # nothing known: raw
