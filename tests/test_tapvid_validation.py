"""TAP-Vid pickles are checked on load: each problem is one line naming the video, never a wrong score."""

import pickle

import numpy as np
import pytest

from bootstap.cli import main as cli


def entry(t=4, n=5, h=32, w=40):
    rng = np.random.default_rng(0)
    return {"video": rng.integers(0, 255, (t, h, w, 3), dtype=np.uint8),
            "points": rng.uniform(0.1, 0.9, (n, t, 2)), "occluded": np.zeros((n, t), bool)}


def broken(kind):
    e = entry()
    if kind == "nan":
        e["points"][2, 1] = np.nan
    elif kind == "pixels":
        e["points"] = e["points"] * [40, 32]
    elif kind == "missing":
        del e["occluded"]
    elif kind == "shapes":
        e["occluded"] = e["occluded"][:, :3]
    return e


@pytest.mark.parametrize("kind, says", [
    ("nan", "vid_bad: 1 of 20 visible points are NaN or inf"),
    ("pixels", "vid_bad: points span x .* these look like pixels, but TAP-Vid stores \\[0, 1\\] \\(divide x by 40"),
    ("missing", "vid_bad: missing key\\(s\\) occluded \\(has video, points\\)"),
    ("shapes", "vid_bad: points \\(5, 4, 2\\) and occluded \\(5, 3\\) do not match"),
])
def test_bad_pickle_is_one_line_naming_the_video(tmp_path, capsys, kind, says):
    import re

    path = tmp_path / "set.pkl"
    path.write_bytes(pickle.dumps({"vid_ok": entry(), "vid_bad": broken(kind)}))
    code = cli(["eval", f"data.path={path}", f"hydra.run.dir={tmp_path / 'run'}", "device=cpu"])
    err = capsys.readouterr().err
    assert code == 2
    assert "Traceback" not in err
    lines = [x for x in err.splitlines() if x.strip()]
    assert re.search(says, lines[-1]), lines


def test_nan_at_occluded_points_is_fine():
    from bootstap.data.labeled.tapvid import to_labeled_clip

    e = entry()
    e["occluded"][1, 2] = True
    e["points"][1, 2] = np.nan
    clip = to_labeled_clip(e, size=None, name="v")
    assert np.isfinite(clip.tracks).all()
