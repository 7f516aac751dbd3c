"""A tracker for people: frames of any size in, tracks in input pixels out.

Queries are (t, x, y) in input pixels and tracks [Q, T, 2] come back as (x, y) input pixels,
with visibility [Q, T]: the public convention of `model.frames`, which also does every
conversion to and from the model (resize, [-1, 1], raster scaling, axis order).

`Tracker.track` tracks a whole video (online frame by frame, or offline); queries at later
frames are fine either way. `Tracker.session` (`model.online.OnlineSession`) tracks a live
stream one frame at a time and takes new queries, and drops old ones, between frames.
"""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
import torch

from model.frames import model_frames, queries_to_model, tracks_from_model
from model.heads import DECODES, decode_clip, decode_near, tracker_certainty
from model.online import OnlineSession
from model.points import check_queries, grid_points
from model.refine import Refiner, RefineConfig, as_config
from model.tapnext import TAPNext
from model.windowed import WindowedSession


@dataclasses.dataclass
class TrackResult:
    tracks: np.ndarray  # float32 [Q, T, 2] (x, y) input pixels
    visible: np.ndarray  # bool [Q, T]
    visible_prob: np.ndarray  # float32 [Q, T]: sigmoid(visibility logit) (x certainty when used)
    size: tuple[int, int]  # input (height, width)
    score: np.ndarray | None = None  # float32 [Q, T]: the refinement's match score (ZNCC), with refine only


def iter_video_frames(path: str | Path) -> Iterator[np.ndarray]:
    """RGB uint8 frames of a video file, decoded one at a time (constant memory)."""
    import av

    try:
        container = av.open(str(path))
    except Exception as e:
        raise ValueError(f"{path}: cannot open video ({type(e).__name__}: {e})") from None
    with container:
        if not container.streams.video:
            raise ValueError(f"{path}: no video stream (streams: {', '.join(st.type for st in container.streams) or 'none'})")
        stream = container.streams.video[0]
        for frame in container.decode(stream):
            # single-threaded swscale: its thread pool deadlocks in processes forked after a conversion
            yield frame.reformat(format="rgb24", threads=1).to_ndarray()


class Tracker:
    """Online (frame by frame, constant memory) or offline TAPNext tracking in input pixels.

    support_grid: n adds an n x n grid of support points at frame 0, tracked jointly and
    dropped from the output (method.md §G.2). use_certainty applies the §A.8 rule
    (visible = sigmoid(logit) * certainty > 0.5, else logit > 0); the certainty window is in
    coordinate-head bins. compile: online frames run through `torch.compile(model)` (fused
    kernels for the overhead-bound per-frame step; the first frames pay the compile time, see
    bench/RESULTS.md). batch_queries: offline, track at most this many queries per model call
    (bounds memory; point tokens attend to each other, so the numbers change a little).
    The model runs in eval mode during `track` and is put back in its previous mode afterwards.
    refine: "zncc" (or a `model.refine.RefineConfig`) refines the network's tracks on the input frames at
    `size` (256) on the long side by template matching, offline and online (`model.refine`); the result
    then carries the match score per point and frame, and a point whose match is lost is reported occluded
    (`RefineConfig.occlude_below`). Default: none (the network alone).
    decode: "motion" (default) takes, from the frame after each query's frame on, each axis's mode nearest the
    previous frame's point (`model.heads.decode_near`: a mean shift of the soft-argmax window, then the official
    soft-argmax around that mode's bin); "axis" is the
    official decoding (each axis's argmax, then the soft-argmax around it), which jumps along one axis where
    that axis's distribution is broad (docs/results.md §6). The network, its losses and its exported formats
    are the same either way: only the reading of its coordinate logits differs. Online and offline alike.
    window: n runs the network in windows of n frames, each re-anchored on the tracks' points at its first frame
    (the refined points where refine is on): long footage never takes the network past the clip lengths it was
    trained on (`model.windowed`). Online and offline alike (offline runs the same session frame by frame).
    """

    def __init__(self, model: TAPNext, device: str | torch.device = "cpu", use_certainty: bool = False,
                 certainty_radius: int = 8, support_grid: int = 0, autocast_dtype: torch.dtype | None = None,
                 compile: bool = False, batch_queries: int | None = None,
                 refine: RefineConfig | str | None = None, window: int | None = None, decode: str = "motion"):
        if batch_queries is not None and batch_queries < 1:
            raise ValueError(f"batch_queries must be >= 1 or None, got {batch_queries}")
        if window is not None and window < 2:
            raise ValueError(f"window must be >= 2 frames or None, got {window}")
        if decode not in DECODES:
            raise ValueError(f"decode must be one of {', '.join(DECODES)}, got {decode!r}")
        self.window, self.decode = window, decode
        self.model = model.to(device)
        # the per-frame step is a fixed-shape graph; `step` (a Python int) becomes dynamic on recompile
        self._frame_model = torch.compile(self.model) if compile else self.model
        self.device = torch.device(device)
        self.use_certainty = use_certainty
        self.certainty_radius = certainty_radius
        self.support_grid = support_grid
        self.autocast_dtype = autocast_dtype
        self.batch_queries = batch_queries
        cfg = as_config(refine)
        self.refiner = Refiner(cfg, self.device) if cfg.enabled else None

    # ------------------------------------------------------------------ helpers
    def _model_queries(self, queries_txy: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
        q = check_queries(queries_txy)
        if self.support_grid:
            q = np.concatenate([q, grid_points(size, self.support_grid)], 0)
        return torch.from_numpy(queries_to_model(q, size, self.model.image_size))[None].to(self.device)

    @contextlib.contextmanager
    def _eval_mode(self):
        if not self.model.training:  # the usual case, and an online session's every frame: nothing to switch
            yield
            return
        was_training = self.model.training
        self.model.eval()
        try:
            yield
        finally:
            self.model.train(was_training)

    def _step(self, frames: torch.Tensor, queries: torch.Tensor | None, state, online: bool = False,
              hidden: torch.Tensor | None = None, prev: torch.Tensor | None = None):
        """(tracks [T, Q, 2] (y, x) model px, visible prob [T, Q], visible [T, Q], state).

        decode="motion": offline (a whole clip, `queries` given) frame by frame from each query; online (one
        frame) from `prev` [Q, 2] (y, x) model px, the previous frame's points (nan: the official decoding)."""
        model = self._frame_model if online else self.model
        kw = {} if hidden is None else {"hidden_points": hidden}
        with torch.inference_mode(), torch.autocast(self.device.type, dtype=self.autocast_dtype or torch.bfloat16,
                                                    enabled=self.autocast_dtype is not None):
            tracks, logits, vis, state = model(frames[None], queries, state, **kw)
        tracks, prob = tracks.float(), torch.sigmoid(vis.float())[..., 0]
        if self.decode == "motion":
            tracks = self._motion(tracks, logits.float(), queries if prev is None else None, prev)
        if self.use_certainty:  # the certainty window lives in coordinate-head bins
            bins = tracks / tracks.new_tensor(self.model.bin_size)
            prob = prob * tracker_certainty(bins, logits.float(), self.certainty_radius, self.model.num_bins[0])[..., 0]
            visible = prob > 0.5
        else:
            visible = vis[..., 0] > 0
        return tracks[0], prob[0], visible[0], state

    def _motion(self, tracks: torch.Tensor, logits: torch.Tensor, queries: torch.Tensor | None,
                prev: torch.Tensor | None) -> torch.Tensor:
        """decode="motion" of the model's output [1, T, Q, 2] (y, x) model px (module heads, in bins)."""
        bin_size = tracks.new_tensor(self.model.bin_size)
        by = self.model.num_bins[0]
        if prev is not None:  # online: one frame
            near = decode_near(logits[0, 0], torch.nan_to_num(prev / bin_size), by) * bin_size
            return torch.where(torch.isnan(prev), tracks[0, 0], near)[None, None]
        if queries is None or tracks.shape[1] < 2:
            return tracks
        q = queries[0].float()
        q = torch.cat([q[:, :1], q[:, 1:] / bin_size], -1)
        return (decode_clip(logits[0], tracks[0] / bin_size, q, by) * bin_size)[None]

    def _finish(self, tracks_yx: torch.Tensor, prob: torch.Tensor, visible: torch.Tensor,
                size: tuple[int, int]) -> TrackResult:
        """[T, Q, ...] model outputs -> a TrackResult [Q, T, ...] in input pixels."""
        xy = tracks_from_model(tracks_yx.cpu().numpy(), size, self.model.image_size).transpose(1, 0, 2)
        return TrackResult(tracks=np.ascontiguousarray(xy), visible=np.ascontiguousarray(visible.cpu().numpy().T),
                           visible_prob=np.ascontiguousarray(prob.cpu().numpy().T, dtype=np.float32), size=size)

    def _offline(self, frames: np.ndarray, queries: np.ndarray) -> TrackResult:
        if frames.ndim != 4:
            raise ValueError(f"video must be [T,H,W,3], got shape {frames.shape}")
        size, n = tuple(frames.shape[1:3]), len(queries)
        if n and queries[:, 0].max() >= len(frames):
            raise ValueError(f"a query time is past the last frame ({len(frames)} frames)")
        x = model_frames(frames, self.model.image_size, self.device)
        step = self.batch_queries or max(n, 1)
        parts = []
        for i in range(0, n, step):
            tracks, prob, visible, _ = self._step(x, self._model_queries(queries[i:i + step], size), None)
            k = len(queries[i:i + step])  # support points come after the queries: dropped
            parts.append((tracks[:, :k], prob[:, :k], visible[:, :k]))
        if not parts:
            t = len(frames)
            return self._finish(torch.zeros(t, 0, 2), torch.zeros(t, 0), torch.zeros(t, 0, dtype=torch.bool), size)
        result = self._finish(*(torch.cat(p, 1) for p in zip(*parts)), size)
        if self.refiner is not None:
            tracks, score = self.refiner.offline(frames, result.tracks, queries)
            result = dataclasses.replace(result, tracks=tracks.astype(np.float32), score=score.astype(np.float32),
                                         visible=self.refiner.cfg.occluded(result.visible, score, tracks,
                                                                           frames.shape[1:3]))
        return result

    # ------------------------------------------------------------------ API
    def session(self, queries=None, reserve: int = 0, template: bool = True) -> OnlineSession:
        """An online session: `step(frame)` one frame at a time, with queries added and removed mid-stream.

            s = tracker.session([[0, 120, 80]])       # (t, x, y) input pixels; id 0
            for frame in camera:
                out = s.step(frame)                   # out.ids, out.tracks [Q, 2] (x, y), out.visible
                if saw_something:
                    s.add_queries([[s.next_frame, x, y]])   # starts at the next frame: no replay
                s.remove_queries([0])                 # frees the track's state

        `Tracker.track(online=True)` is this session with `template=False` (nothing is added).
        A track added after the first frame starts from the state of a tube that has carried the
        learned unknown token all along (method.md §A.4): with template=True (default) a hidden
        one that no other token attends to, so that a session without additions gives exactly
        `track()`'s numbers and frames before an addition are unchanged by it; the new track and
        the others after the addition are close to, not equal to, a run given that query at the
        start (point tokens attend to each other). reserve=k keeps k visible unknown tubes for the
        first k additions, which are then exactly that run. `add_queries(..., passive=True)` adds
        a track the others never attend to (they are unchanged by it, exactly). Removing tracks
        frees their state; the rest stay close to a run that never had them. `model.online` has
        the details, bench/RESULTS.md "Queries added mid-stream" the measured differences.
        """
        return OnlineSession(self, queries, reserve=reserve, template=template)

    def track(self, video: np.ndarray | str | Path | Iterable[np.ndarray], queries: np.ndarray,
              online: bool = True) -> TrackResult:
        """Track `queries` (t, x, y input pixels) through `video` (frames, array or file path)."""
        if isinstance(video, (str, Path)):
            video = iter_video_frames(video)
        queries = np.asarray(queries, np.float32).reshape(-1, 3)
        n = len(queries)
        with self._eval_mode():
            if self.window is not None:
                session = WindowedSession(self, queries, self.window)
            elif not online:
                return self._offline(np.asarray(list(video) if not isinstance(video, np.ndarray) else video), queries)
            else:
                session = self.session(queries, template=False)
            steps = [session.step(frame) for frame in video]
            if not steps:
                raise ValueError("video has no frames")
            t = len(steps)

            def per_frame(key: str, *tail: int) -> np.ndarray:  # [Q, ...] per frame -> [Q, T, ...]
                return np.ascontiguousarray(np.stack([getattr(s, key) for s in steps], 1).reshape(n, t, *tail))

            return TrackResult(tracks=per_frame("tracks", 2), visible=per_frame("visible"),
                               visible_prob=per_frame("visible_prob"), size=session.size,
                               score=per_frame("score") if self.refiner is not None else None)
