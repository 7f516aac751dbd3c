"""TAP-Vid pickles (method.md §F.2-F.5) -> `LabeledClip`s, and a DAVIS-format writer.

Layouts, all with per-video ``'video'``, ``'points'`` ([N,T,2] (x, y) normalised to [0, 1],
raster) and ``'occluded'`` (bool [N,T]):

* ``davis``: one pickle, a dict ``name -> video dict``; video uint8 [T,H,W,3].
* ``robotap``: the same dict layout, possibly split over several ``robotap_split*.pkl`` files
  that are merged (a directory or a glob).
* ``rgb_stacking``: one pickle, a list of video dicts (named ``<file stem>_<i>``).
* ``kinetics``: 10 shards ``{i:04}_of_0010.pkl``, each a list of video dicts whose ``'video'``
  is a sequence of JPEG bytes (decoded with PIL as tapnet does). The −0.5 px shift that
  ``generate_tapvid.py`` bakes into these points (§B) is kept as is.

Reading is structure driven (dict vs list, arrays vs bytes), so a pickle works whatever its
name; `detect_format` names a layout from file names, falling back on the content.

Frames are resized to ``size`` = (H, W) (default 256x256) by `model.frames.resize_frames`, the
rule the model's inputs follow, and points are scaled by (W, H) of the output, as tapnet's
readers do.
Queries are (t, x, y), the order of every record here (tapnet writes (t, y, x)); they follow
tapnet's ``sample_queries_first`` (each track's first visible frame; never-visible tracks dropped) or ``sample_queries_strided`` (a query at frames 0, s, 2s, ... for
every track visible there, each query with its own copy of the full track).
"""

from __future__ import annotations

import glob
import io
import os
import pickle
import re
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np
from PIL import Image

from bootstap.data.core.partition import SlotSource
from model.files import AtomicFile
from bootstap.data.core.queries import sample_training_queries
from bootstap.data.core.types import LabeledClip
from augment.affine import inside_view
from bootstap.data.core.queries import queries_at
from model.frames import resize_frames

FORMATS = ("davis", "robotap", "rgb_stacking", "kinetics")
_KINETICS_SHARD = re.compile(r"\d{4}_of_\d{4}\.pkl$")

PathLike = str | os.PathLike
Paths = PathLike | Sequence[PathLike]


def resolve_files(path: Paths) -> list[Path]:
    """Pickle files named by a path, a directory (every .pkl in it), a glob, or a list of these."""
    if isinstance(path, (list, tuple)):
        out: list[Path] = []
        for p in path:
            out.extend(resolve_files(p))
        return out
    s = str(path)
    if any(c in s for c in "*?["):
        files = [Path(f) for f in sorted(glob.glob(s))]
    elif Path(s).is_dir():
        files = sorted(Path(s).glob("*.pkl"))
    else:
        files = [Path(s)]
    if not files:
        raise ValueError(f"no TAP-Vid pickle found at {s}")
    for f in files:
        if not f.is_file():
            raise ValueError(f"TAP-Vid pickle {f} does not exist")
    return files


def _load(path: Path) -> Any:
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except (pickle.UnpicklingError, EOFError, OSError, AttributeError, ValueError) as e:
        raise ValueError(f"{path}: cannot unpickle a TAP-Vid dataset: {type(e).__name__}: {e}") from None


def _content_format(data: Any, path: Path) -> str:
    if isinstance(data, Mapping) and data and all(isinstance(v, Mapping) and "video" in v for v in data.values()):
        return "davis"
    if isinstance(data, list) and data and isinstance(data[0], Mapping) and "video" in data[0]:
        video = data[0]["video"]
        if isinstance(video, np.ndarray) and video.dtype == np.uint8 and video.ndim == 4:
            return "rgb_stacking"
        return "kinetics"
    raise ValueError(f"{path}: not a TAP-Vid pickle (expected a dict or list of {{'video','points','occluded'}})")


def detect_format(path: Paths) -> str:
    """'davis', 'robotap', 'rgb_stacking' or 'kinetics' (file names first, else the content)."""
    files = resolve_files(path)
    names = [f.name.lower() for f in files]
    if any(_KINETICS_SHARD.search(n) for n in names):
        return "kinetics"
    for fmt, key in (("robotap", "robotap"), ("rgb_stacking", "rgb_stacking"), ("davis", "davis")):
        if any(key in n for n in names):
            return fmt
    fmt = _content_format(_load(files[0]), files[0])
    return "robotap" if fmt == "davis" and len(files) > 1 else fmt


def decode_video(video: Any) -> np.ndarray:
    """uint8 [T,H,W,3] from an array or from a sequence of encoded (JPEG/PNG) frames."""
    if isinstance(video, np.ndarray) and video.dtype == np.uint8 and video.ndim == 4:
        return video
    frames = []
    for i, b in enumerate(video):
        if isinstance(b, np.ndarray) and b.dtype == np.uint8 and b.ndim == 3:
            frames.append(b)
            continue
        try:
            frames.append(np.asarray(Image.open(io.BytesIO(bytes(b))).convert("RGB")))
        except Exception as e:  # PIL raises several types for bad data
            raise ValueError(f"frame {i}: cannot decode image bytes: {e}") from None
    return np.stack(frames)


def _iter_entries(path: Paths) -> Iterator[tuple[Path, str, Any]]:
    """(file, name, video dict) of every video in the pickle(s), one file loaded at a time."""
    seen: set[str] = set()
    for f in resolve_files(path):
        data = _load(f)
        fmt = _content_format(data, f)
        items = data.items() if fmt == "davis" else ((f"{f.stem}_{i}", v) for i, v in enumerate(data))
        for name, entry in items:
            name = str(name)
            if name in seen:  # merged split files with clashing keys
                name = f"{f.stem}/{name}"
            seen.add(name)
            yield f, name, entry


def iter_raw(path: Paths) -> Iterator[tuple[str, dict[str, Any]]]:
    """(name, video dict) of every video in the pickle(s), one file loaded at a time."""
    for _, name, entry in _iter_entries(path):
        yield name, entry


def sample_queries_first(tracks: np.ndarray, occluded: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """'first' mode: (query_points [M,3] (t,x,y), tracks [M,T,2], occluded [M,T]) for visible tracks."""
    occluded = np.asarray(occluded, dtype=bool)
    keep = (~occluded).any(axis=1)
    tracks, occluded = tracks[keep], occluded[keep]
    t = np.argmax(~occluded, axis=1)
    return queries_at(tracks, np.arange(len(t)), t), tracks, occluded


def sample_queries_strided(
    tracks: np.ndarray, occluded: np.ndarray, stride: int = 5
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """'strided' mode: queries at frames 0, stride, ... for every track visible there.

    Returns (query_points [M,3], tracks [M,T,2], occluded [M,T], trackgroup [M]) in frame-major
    order (all queries of frame 0, then frame ``stride``, ...); trackgroup is the source track.
    """
    occluded = np.asarray(occluded, dtype=bool)
    ids = [np.flatnonzero(~occluded[:, t]) for t in range(0, occluded.shape[1], stride)]
    group = np.concatenate(ids).astype(np.int64) if ids else np.zeros(0, np.int64)
    frames = np.concatenate([np.full(len(v), i * stride) for i, v in enumerate(ids)]) if ids else np.zeros(0)
    return queries_at(tracks, group, frames), tracks[group], occluded[group], group


def check_entry(entry: Any, name: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(video uint8 [T,H,W,3], points [N,T,2] in [0, 1], occluded [N,T]) of a TAP-Vid video dict, or a
    one-line ValueError naming the video: missing keys, shapes that disagree, NaN/inf at visible
    points, coordinates that are pixels rather than the format's [0, 1]."""
    if not isinstance(entry, Mapping):
        raise ValueError(f"{name}: a video entry must be a dict with video/points/occluded, got {type(entry).__name__}")
    missing = [k for k in ("video", "points", "occluded") if k not in entry]
    if missing:
        raise ValueError(f"{name}: missing key(s) {', '.join(missing)} (has {', '.join(map(str, entry)) or 'none'})")
    video = decode_video(entry["video"])
    points = np.asarray(entry["points"], dtype=np.float64)
    occluded = np.asarray(entry["occluded"], dtype=bool)
    if points.ndim != 3 or points.shape[:2] != occluded.shape or points.shape[2] != 2:
        raise ValueError(f"{name}: points {points.shape} and occluded {occluded.shape} do not match [N,T,2]/[N,T]")
    if points.shape[1] != len(video):
        raise ValueError(f"{name}: {points.shape[1]} track frames for {len(video)} video frames")
    vis = points[~occluded]
    bad = ~np.isfinite(vis).all(axis=-1)
    if bad.any():
        raise ValueError(f"{name}: {int(bad.sum())} of {len(vis)} visible points are NaN or inf")
    if vis.size and (vis.max() > 1.5 or vis.min() < -0.5):
        h, w = video.shape[1:3]
        raise ValueError(f"{name}: points span x {vis[:, 0].min():.1f}..{vis[:, 0].max():.1f}, y {vis[:, 1].min():.1f}.."
                         f"{vis[:, 1].max():.1f}: these look like pixels, but TAP-Vid stores [0, 1] (divide x by "
                         f"{w} and y by {h})")
    return video, np.where(np.isfinite(points), points, 0.0), occluded


def to_labeled_clip(
    entry: Mapping[str, Any], query_mode: str = "first", size: tuple[int, int] | None = (256, 256),
    stride: int = 5, name: str = "",
) -> LabeledClip:
    """One TAP-Vid video dict -> LabeledClip at ``size`` (None = source resolution).

    The entry is checked first (`check_entry`): a ValueError names the video and what is wrong."""
    video, points, occluded = check_entry(entry, name)
    if size is not None:
        video = resize_frames(video, size)
    h, w = video.shape[1:3]
    tracks = (points * np.array([w, h])).astype(np.float32)
    if query_mode == "first":
        query, tracks, occluded = sample_queries_first(tracks, occluded)
    elif query_mode == "strided":
        query, tracks, occluded, _ = sample_queries_strided(tracks, occluded, stride)
    else:
        raise ValueError(f"query_mode must be 'first' or 'strided', got {query_mode!r}")
    return LabeledClip(video=video, tracks=tracks, occluded=occluded, query_points=query, source=name)


def iter_tapvid(
    path: Paths, query_mode: str = "first", size: tuple[int, int] | None = (256, 256), stride: int = 5
) -> Iterator[LabeledClip]:
    """Every video of a TAP-Vid dataset as a LabeledClip (source = video name); a bad video is a ValueError
    naming its file and the video."""
    for f, name, entry in _iter_entries(path):
        try:
            clip = to_labeled_clip(entry, query_mode, size, stride, name)
        except ValueError as e:
            raise ValueError(f"{f}: {e}") from None
        yield clip


def load_tapvid(
    path: Paths, query_mode: str = "first", size: tuple[int, int] | None = (256, 256), stride: int = 5
) -> list[LabeledClip]:
    return list(iter_tapvid(path, query_mode, size, stride))


def _entry(item: Any, i: int) -> tuple[str, dict[str, Any]]:
    if isinstance(item, LabeledClip):
        h, w = item.video.shape[1:3]
        points = np.asarray(item.tracks, dtype=np.float32) / np.array([w, h], dtype=np.float32)
        return item.source or f"video_{i:04d}", {"video": item.video, "points": points, "occluded": item.occluded}
    if isinstance(item, Mapping) and {"video", "points", "occluded"} <= set(item):
        return str(item.get("name") or f"video_{i:04d}"), {k: item[k] for k in ("video", "points", "occluded")}
    raise ValueError(f"clip {i}: expected a LabeledClip or a dict with video/points/occluded, got {type(item).__name__}")


def write_tapvid_pickle(
    path: PathLike, clips: Iterable[Any] | Mapping[str, Any], layout: str = "davis", jpeg_quality: int = 95
) -> None:
    """Write clips as a TAP-Vid pickle (atomically: temp file + rename).

    ``clips``: LabeledClips (tracks are normalised by their video's (W, H)), dicts with
    'video'/'points' (normalised)/'occluded' (and an optional 'name'), or a dict name -> dict.
    ``layout``: 'davis' / 'robotap' (dict name -> video), 'rgb_stacking' (list), 'kinetics'
    (list, frames as JPEG bytes, float64 points).
    """
    if layout not in FORMATS:
        raise ValueError(f"layout must be one of {FORMATS}, got {layout!r}")
    items = [dict(v, name=k) for k, v in clips.items()] if isinstance(clips, Mapping) else list(clips)
    out: dict[str, dict[str, Any]] = {}
    for i, item in enumerate(items):
        name, e = _entry(item, i)
        video = np.asarray(e["video"])
        points = np.asarray(e["points"], dtype=np.float32)
        occ = np.asarray(e["occluded"], dtype=bool)
        if video.dtype != np.uint8 or video.ndim != 4 or video.shape[-1] != 3:
            raise ValueError(f"{name}: video must be uint8 [T,H,W,3], got {video.dtype} {video.shape}")
        if points.shape != occ.shape + (2,) or occ.shape[1:] != (len(video),):
            raise ValueError(f"{name}: points {points.shape} / occluded {occ.shape} do not fit {len(video)} frames")
        while name in out:
            name = f"{name}_dup"
        out[name] = {"video": video, "points": points, "occluded": occ}
    if layout == "kinetics":
        data: Any = [
            {"video": [_jpeg(f, jpeg_quality) for f in e["video"]], "points": e["points"].astype(np.float64),
             "occluded": e["occluded"]}
            for e in out.values()
        ]
    elif layout == "rgb_stacking":
        data = list(out.values())
    else:
        data = out
    with AtomicFile(path) as f:
        pickle.dump(data, f.file, protocol=pickle.HIGHEST_PROTOCOL)


def _jpeg(frame: np.ndarray, quality: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


class TapVidSource(SlotSource):
    """Endless labeled training clips from TAP-Vid pickles (e.g. finetuning on a labeled domain).

    Each video is one unit (split over readers by `partition.py`); an epoch visits this
    reader's videos in a shuffled order, one random ``length``-frame window each (videos shorter
    than ``length`` are skipped), resized to ``size``, with ``num_points`` training queries
    (`queries.sample_training_queries`, §D.2 mixture, repeated to exactly ``num_points``).
    The pickles are loaded once, at the first iteration; only this reader's videos are kept
    (with fewer videos than readers every reader keeps all, with its own order and windows).
    State = (epoch, position).
    """

    def __init__(self, path: Paths, size: tuple[int, int] = (256, 256), num_points: int = 256, length: int = 24,
                 seed: int = 0, rank: int = 0, world_size: int = 1, worker: int = 0, num_workers: int = 1,
                 p_first: float = 0.8) -> None:
        super().__init__("tapvid", rank, world_size, worker, num_workers)
        self.path, self.size, self.num_points, self.length = path, (int(size[0]), int(size[1])), num_points, length
        self.seed, self.p_first = int(seed), float(p_first)
        self._videos: list[tuple[str, dict[str, Any]]] | None = None

    def _load(self) -> list[tuple[str, dict[str, Any]]]:
        if self._videos is None:
            self.refresh_reader()
            raw = list(iter_raw(self.path))
            mine = self.reader.units(len(raw)) if self.reader.by_unit(len(raw)) else range(len(raw))
            self._videos = [raw[i] for i in mine if self._usable(*raw[i])]
            if not self._videos:
                raise ValueError(f"TapVidSource: no video of >= {self.length} frames in {self.path}")
        return self._videos

    def _usable(self, name: str, entry: Mapping[str, Any]) -> bool:
        if len(entry["video"]) < self.length:
            self.skips.skip(name, f"too short: {len(entry['video'])} frames for a {self.length}-frame clip")
            return False
        return True

    def make(self, name: str, entry: Mapping[str, Any], rng: np.random.Generator) -> LabeledClip:
        t0 = int(rng.integers(0, len(entry["video"]) - self.length + 1))
        sl = slice(t0, t0 + self.length)
        video = resize_frames(decode_video(entry["video"][sl]), self.size)
        h, w = self.size
        tracks = (np.asarray(entry["points"], dtype=np.float64)[:, sl] * np.array([w, h])).astype(np.float32)
        occ = np.asarray(entry["occluded"], dtype=bool)[:, sl] | ~inside_view(tracks, (h, w))
        idx, query = sample_training_queries(tracks, occ, self.num_points, rng, self.p_first, pad=True)
        return LabeledClip(video, tracks[idx], occ[idx], query, source=f"{name}@{t0}")

    def __iter__(self) -> Iterator[LabeledClip]:
        videos = self._load()
        while True:
            order = np.random.default_rng([self.seed, self.epoch, self.reader.index]).permutation(len(videos))
            if self.pos >= len(order):
                self.epoch, self.pos = self.epoch + 1, 0
                continue
            rng = np.random.default_rng([self.seed, self.reader.index, self.epoch, self.pos])
            name, entry = videos[int(order[self.pos])]
            self.pos += 1
            clip = self.make(name, entry, rng)
            if len(clip.tracks) == 0:
                self.skips.skip(clip.source, "no track visible in the window")
                continue
            yield clip

    def state_dict(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "pos": self.pos}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.epoch, self.pos = int(state["epoch"]), int(state["pos"])
