"""Online tracking sessions: frames one at a time, queries added and removed mid-stream.

`Tracker.session()` returns an `OnlineSession`. `step(frame)` tracks one frame and returns the
tracks of the current ids; `add_queries(points_txy)` starts new tracks at the next frame (or a
later one) without replaying earlier frames; `remove_queries(ids)` drops tracks and frees their
state. Points are the public (t, x, y) input pixels of `model.frames`.

How a track starts mid-stream (method.md §A.4, §A.6, §A.9). Before its query frame a point token
is the learned unknown token, the same vector for every track, and every tube starts from the
same reset at frame 0, so all tubes that have been unknown since frame 0 carry one and the same
state (bit for bit: the test checks it). What a new track would hold had it been given at
frame 0 is that unknown state, with one difference: image tokens attend to point tokens, so in
such a run every other token would also have seen one more unknown token on every frame. So:

* reserve=k (exact): k extra tubes that are unknown until filled. The first k non-passive
  additions take them: filling one is exactly giving the query at frame 0 with its query frame
  set, as unknown tokens do not depend on the point. Cost: the k tubes are tracked (unknown
  tokens) from frame 0, and those never filled perturb the others like any extra query.
* template=True (the default, approximate): one extra unknown tube that no other token attends
  to (`TAPNext.forward(hidden_points=...)`), so it changes nothing; a new track's recurrent
  state (LRU and conv caches of every layer) is copied from it. Exact: a session without
  additions equals `Tracker.track(online=True)`, and every frame before an addition is
  unchanged by it. Approximate: the new track versus one given at frame 0 (the others never saw
  it before), and the other tracks after the addition (they attend to it from then on, as in
  any run with one more query). bench/RESULTS.md "Queries added mid-stream" has the numbers.
* passive=True on `add_queries`: the new track is hidden too, so it never changes the other
  tracks (exact for them); it still attends to them.
* `remove_queries` drops the tubes. The remaining tracks then equal a run without those
  tracks only approximately: their state carries what they saw of the removed ones (measured
  in the same place).
"""

from __future__ import annotations

import dataclasses
from typing import Iterable

import numpy as np
import torch

from model.blocks import RecurrentBlockCache
from model.frames import model_frames, queries_to_model, tracks_from_model
from model.points import check_queries, grid_points


NEVER = float(2**40)  # query time of tubes that stay unknown (template, unfilled reserves)


@dataclasses.dataclass
class StepResult:
    """One frame of an online session, for the current track ids in increasing order."""

    frame: int
    ids: np.ndarray  # int64 [Q]
    tracks: np.ndarray  # float32 [Q, 2] (x, y) input pixels
    visible: np.ndarray  # bool [Q]
    visible_prob: np.ndarray  # float32 [Q]
    score: np.ndarray | None = None  # float32 [Q]: the refinement's match score (nan before a query frame)


@dataclasses.dataclass
class _Slot:
    kind: str  # 'track' | 'support' | 'reserve' | 'template'
    id: int = -1  # track id ('track' only)
    tyx: tuple[float, float, float] = (NEVER, 0.0, 0.0)  # model-pixel query
    hidden: bool = False  # no other token attends to it
    prev: tuple[float, float] | None = None  # decode="motion": its point (y, x model px) at the last frame


class OnlineSession:
    """Frame-by-frame tracking whose set of queries can change between frames.

    queries_txy: the tracks given at the start (ids 0..n-1); they may have later query frames.
    reserve, template: how tracks added after the first frame start (module docstring).
    `next_frame` is the index of the frame the next `step` tracks (frames tracked so far).
    """

    def __init__(self, tracker, queries_txy=None, reserve: int = 0, template: bool = True, refine: bool = True):
        if reserve < 0:
            raise ValueError(f"reserve must be >= 0, got {reserve}")
        self.tracker = tracker
        self.reserve, self.template = int(reserve), bool(template)
        self.next_frame = 0
        self.size: tuple[int, int] | None = None
        self._slots: list[_Slot] = []
        self._pending: list[tuple[int, np.ndarray, bool]] = []  # (id, (t, x, y), passive) before frame 0
        self._state = None
        self._next_id = 0
        on = refine and getattr(tracker, "refiner", None) is not None  # refine=False: the network alone
        self._refine = tracker.refiner.session() if on else None
        if queries_txy is not None:
            self.add_queries(queries_txy)

    # ------------------------------------------------------------------ queries
    @property
    def ids(self) -> np.ndarray:
        """Ids of the current tracks, in increasing order."""
        if self._state is None:
            return np.array([i for i, _, _ in self._pending], np.int64)
        return np.array(sorted(s.id for s in self._slots if s.kind == "track"), np.int64)

    def add_queries(self, points_txy, passive: bool = False) -> np.ndarray:
        """Start tracks at (t, x, y) input pixels, t >= `next_frame`; returns their new ids.

        Before the first frame this is the same as passing them to the session. Later, each
        takes a reserved tube (exact) or a copy of the template tube's state (approximate), in
        that order; passive tracks are never attended to by the others and skip the reserves.
        """
        q = check_queries(points_txy, self.next_frame)
        ids = np.arange(self._next_id, self._next_id + len(q), dtype=np.int64)
        if self._refine is not None:  # templates are taken at each query's frame
            self._refine.add(ids, q)
        if self._state is None:
            self._pending += [(int(i), p, bool(passive)) for i, p in zip(ids, q)]
            self._next_id += len(q)
            return ids
        free = [] if passive else [j for j, s in enumerate(self._slots) if s.kind == "reserve"]
        source = self._unknown_source() if len(q) > len(free) else None  # raises before anything changes
        tyx = queries_to_model(q, self.size, self.tracker.model.image_size)
        for k, (i, p) in enumerate(zip(ids, tyx)):
            slot = _Slot("track", int(i), tuple(float(v) for v in p), bool(passive))
            if k < len(free):
                self._slots[free[k]] = slot
            else:
                self._append(slot, source)
        self._next_id += len(q)
        self._sync()
        return ids

    def remove_queries(self, ids: Iterable[int] | int) -> None:
        """Stop tracking these ids and free their state (the other tracks keep theirs)."""
        ids = {int(i) for i in np.atleast_1d(np.asarray(ids if np.isscalar(ids) else list(ids), dtype=np.int64))}
        unknown = ids - set(self.ids.tolist())
        if unknown:
            raise ValueError(f"no track with id {min(unknown)} (current ids: {self.ids.tolist()})")
        if self._refine is not None:
            self._refine.remove(sorted(ids))
        if self._state is None:
            self._pending = [p for p in self._pending if p[0] not in ids]
            return
        keep = [j for j, s in enumerate(self._slots) if not (s.kind == "track" and s.id in ids)]
        hw = self._image_tubes()
        rows = torch.cat([torch.arange(hw), hw + torch.tensor(keep, dtype=torch.long)]).to(self.tracker.device)
        self._state.hidden_state = [RecurrentBlockCache(c.rg_lru_state.index_select(0, rows),
                                                        c.conv1d_state.index_select(0, rows))
                                    for c in self._state.hidden_state]
        self._slots = [self._slots[j] for j in keep]
        self._sync()

    # ------------------------------------------------------------------ frames
    def step(self, frame: np.ndarray) -> StepResult:
        """Track one RGB uint8 [H, W, 3] frame; returns the current tracks at it."""
        frame, tr = np.asarray(frame), self.tracker
        if frame.ndim != 3:
            raise ValueError(f"a frame must be RGB uint8 [H,W,3], got shape {frame.shape}")
        if self.size is not None and tuple(frame.shape[:2]) != self.size:
            raise ValueError(f"frame size changed from {self.size} to {frame.shape[:2]}")
        x = model_frames(frame[None], tr.model.image_size, tr.device)
        if self.size is None:
            self.size = tuple(frame.shape[:2])
            self._start()
        hidden = self._hidden()
        t = self.next_frame
        prev = None
        if getattr(tr, "decode", "axis") == "motion":  # from each slot's point at the last frame, after its query frame
            prev = torch.tensor([s.prev if s.prev is not None and s.tyx[0] < t else (float("nan"),) * 2
                                 for s in self._slots], dtype=torch.float32, device=tr.device).reshape(-1, 2)
        with tr._eval_mode():
            if self._state.hidden_state is None:  # frame 0: no recurrent state yet (reset)
                tracks, prob, visible, state = tr._step(x, self._state.query_points, None, online=True, hidden=hidden,
                                                        prev=prev)
            else:
                tracks, prob, visible, state = tr._step(x, None, self._state, online=True, hidden=hidden, prev=prev)
        self._state = state
        if prev is not None:
            now = tracks[0].cpu().tolist()
            for s, p in zip(self._slots, now):
                if s.tyx[0] < t:
                    s.prev = (p[0], p[1])
                elif int(round(s.tyx[0])) == t:  # its query frame: the next frame seeks from the query point
                    s.prev = (s.tyx[1], s.tyx[2])
        cols = sorted((s.id, j) for j, s in enumerate(self._slots) if s.kind == "track")
        j = torch.tensor([c[1] for c in cols], dtype=torch.long, device=tracks.device)
        xy = tracks_from_model(tracks[0].index_select(0, j).cpu().numpy(), self.size, tr.model.image_size)
        ids = np.array([c[0] for c in cols], np.int64)
        score, vis = None, visible[0].index_select(0, j).cpu().numpy()
        if self._refine is not None:
            xy, score = self._refine.step(self.next_frame, frame, ids, xy)
            xy, score = xy.astype(np.float32), score.astype(np.float32)
            vis = self._refine.cfg.occluded(vis, score, xy, frame.shape[:2])
        out = StepResult(self.next_frame, ids, xy, vis, prob[0].index_select(0, j).cpu().numpy().astype(np.float32),
                         score)
        self.next_frame += 1
        return out

    # ------------------------------------------------------------------ internals
    def _start(self) -> None:
        """Lay out the tubes at the first frame: tracks, support grid, reserves, template."""
        from model.tapnext import TAPNextTrackingState

        mm = self.tracker.model.image_size
        for i, p, passive in self._pending:
            self._slots.append(_Slot("track", i, tuple(float(v) for v in queries_to_model(p, self.size, mm)[0]), passive))
        self._pending = []
        if self.tracker.support_grid:
            for p in queries_to_model(grid_points(self.size, self.tracker.support_grid), self.size, mm):
                self._slots.append(_Slot("support", tyx=tuple(float(v) for v in p)))
        self._slots += [_Slot("reserve") for _ in range(self.reserve)]
        if self.template:
            self._slots.append(_Slot("template", hidden=True))
        self._state = TAPNextTrackingState(step=0, query_points=None, hidden_state=None)
        self._sync()

    def _image_tubes(self) -> int:
        return self._state.hidden_state[0].rg_lru_state.shape[0] - len(self._slots)

    def _unknown_source(self) -> int:
        """Slot whose tube has been unknown on every tracked frame (the template first)."""
        for j, s in enumerate(self._slots):
            if s.kind == "template":
                return j
        for j, s in enumerate(self._slots):
            if s.tyx[0] >= self.next_frame and not s.hidden:
                return j
        raise ValueError("no unknown-token tube to start a new track from: open the session with "
                         "template=True (the default) or reserve=k")

    def _append(self, slot: _Slot, source: int) -> None:
        """A new tube at the end, its recurrent state copied from the unknown tube of slot `source`."""
        row = self._image_tubes() + source
        self._state.hidden_state = [
            RecurrentBlockCache(torch.cat([c.rg_lru_state, c.rg_lru_state[row:row + 1]]),
                                torch.cat([c.conv1d_state, c.conv1d_state[row:row + 1]]))
            for c in self._state.hidden_state]
        self._slots.append(slot)

    def _sync(self) -> None:
        """The model-side query table [1, Q, 3] (t, y, x) from the slots."""
        q = torch.tensor([s.tyx for s in self._slots], dtype=torch.float32).reshape(1, -1, 3)
        self._state.query_points = q.to(self.tracker.device)

    def _hidden(self) -> torch.Tensor | None:
        if not any(s.hidden for s in self._slots):
            return None
        return torch.tensor([[s.hidden for s in self._slots]], device=self.tracker.device)
