"""Kubric MOVi-F as published by CoTracker (method.md §F.6(d)) as a labeled `ClipSource`.

Layout: ``root/<seq>/<seq>.npy`` is a pickled dict with ``'coords'`` float [N,T,2] (x, y pixels
of the stored frames) and ``'visibility'`` [N,T], which despite its name holds **occlusion**
flags (CoTracker's loader negates it to get visibility), and ``root/<seq>/frames/*.png``
(sorted). The coordinate convention of the release is undocumented: coordinates are read as
raster (pixel i spans [i, i+1)); ``pixel_centre=True`` reads them as pixel-centre indices and
adds 0.5.

Per clip: a random temporal window of ``length`` frames, frames resized to ``size`` (points
scaled by the per-axis size ratio), points outside the frame marked occluded, and
``num_points`` queries from the §D.2 0.8/0.2 mixture (`queries.sample_training_queries`,
repeated to exactly ``num_points`` when fewer tracks are usable).

Splits: like CoTracker, the first ``num_val`` sequences (sorted by name) are 'val', the rest
'train'. 'train' reshuffles every epoch (one clip per sequence per epoch); 'val' is fixed:
sequences in order, the window at frame 0 and queries seeded by the sequence alone. Train
sequences are split over readers (rank, DataLoader worker) by `partition.py`: by sequence when
there are at least as many as readers, else by clip. State = (epoch, position).
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any, Iterator

import cv2
import numpy as np

from augment.affine import inside_view
from bootstap.data.core.queries import sample_training_queries
from bootstap.data.core.types import LabeledClip
from bootstap.data.core.partition import SlotSource
from model.frames import resize_frames, scale_points


def list_sequences(root: str | os.PathLike) -> list[str]:
    """Sequence names under ``root`` that have ``<seq>/<seq>.npy`` and a ``frames`` folder."""
    r = Path(root)
    if not r.is_dir():
        return []
    return sorted(d.name for d in r.iterdir() if (d / f"{d.name}.npy").is_file() and (d / "frames").is_dir())


def read_annotations(seq_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(coords float64 [N,T,2], occluded bool [N,T]) of one sequence; raises ValueError."""
    npy = seq_dir / f"{seq_dir.name}.npy"
    try:
        raw = np.load(npy, allow_pickle=True)
    except (OSError, ValueError, EOFError, pickle.UnpicklingError) as e:
        raise ValueError(f"unreadable annotations: {type(e).__name__}: {e}") from None
    ann = raw.item() if isinstance(raw, np.ndarray) and raw.dtype == object and raw.ndim == 0 else raw
    if not isinstance(ann, dict) or "coords" not in ann or "visibility" not in ann:
        raise ValueError("annotations are not a dict with 'coords' and 'visibility'")
    coords = np.asarray(ann["coords"], dtype=np.float64)
    occluded = np.asarray(ann["visibility"]).astype(bool)  # the file's "visibility" = occlusion flags
    if coords.ndim != 3 or coords.shape[2] != 2 or occluded.shape != coords.shape[:2]:
        raise ValueError(f"coords {coords.shape} / visibility {occluded.shape} are not [N,T,2] / [N,T]")
    return coords, occluded


class KubricSource(SlotSource):
    """Endless, resumable `LabeledClip`s from a CoTracker kubric_movif folder."""

    def __init__(
        self, root: str | os.PathLike, length: int = 24, num_points: int = 256,
        size: tuple[int, int] = (256, 256), seed: int = 0, rank: int = 0, world_size: int = 1,
        worker: int = 0, num_workers: int = 1, split: str = "train", num_val: int = 30,
        p_first: float = 0.8, pixel_centre: bool = False,
    ) -> None:
        if split not in ("train", "val"):
            raise ValueError(f"split must be 'train' or 'val', got {split!r}")
        if length < 2 or num_points < 1:
            raise ValueError(f"length must be >= 2 and num_points >= 1, got {length}, {num_points}")
        super().__init__(f"kubric-{split}", rank, world_size, worker, num_workers)
        self.root, self.length, self.num_points = Path(root), int(length), int(num_points)
        self.size, self.seed, self.split, self.num_val = (int(size[0]), int(size[1])), int(seed), split, int(num_val)
        self.p_first, self.pixel_centre = float(p_first), bool(pixel_centre)
        self._seqs: list[str] | None = None
        self._bad: set[str] = set()

    @property
    def split_sequences(self) -> list[str]:
        """Every sequence of this split (the same list on every reader)."""
        if self._seqs is None:
            names = list_sequences(self.root)
            self._seqs = names[: self.num_val] if self.split == "val" else names[self.num_val :]
        return self._seqs

    @property
    def by_unit(self) -> bool:
        return self.split == "val" or self.reader.by_unit(len(self.split_sequences))

    @property
    def sequences(self) -> list[str]:
        """The sequences this reader opens ('val' is never split: every reader sees all of it)."""
        seqs = self.split_sequences
        return seqs if self.split == "val" else [seqs[i] for i in self.reader.units(len(seqs))]

    def order(self, epoch: int) -> list[int]:
        """Indices into `sequences` of this reader's clips of an epoch, in reading order."""
        n = len(self.sequences)
        if n == 0:
            raise ValueError(
                f"KubricSource: no {self.split!r} sequences under {self.root} (found {len(list_sequences(self.root))} "
                f"with <seq>/<seq>.npy and frames/, first {self.num_val} are 'val')"
            )
        if self.split == "val":
            return list(range(n))
        r = self.reader
        if self.by_unit:
            return np.random.default_rng([self.seed, epoch, r.index]).permutation(n).tolist()
        # fewer sequences than readers: one shared list of ceil(R / n) permutations, every R-th item each
        rng = np.random.default_rng([self.seed, epoch])
        perm = np.concatenate([rng.permutation(n) for _ in range(-(-r.count // n))]).tolist()
        return [k for p, k in enumerate(perm) if r.owns_position(p, n)]

    def _clip_rng(self, epoch: int, pos: int, seq_index: int) -> np.random.Generator:
        if self.split == "val":
            return np.random.default_rng([self.seed, 1, seq_index])
        return np.random.default_rng([self.seed, 0, self.reader.index, epoch, pos])

    def read_clip(self, name: str, rng: np.random.Generator) -> LabeledClip:
        """One clip of sequence ``name``; raises ValueError (the skip reason)."""
        seq_dir = self.root / name
        coords, occluded = read_annotations(seq_dir)
        frames = sorted(p for p in (seq_dir / "frames").iterdir() if p.suffix.lower() == ".png")
        t_total = min(len(frames), coords.shape[1])
        if len(frames) != coords.shape[1]:
            raise ValueError(f"{len(frames)} frames but {coords.shape[1]} annotated time steps")
        if t_total < self.length:
            raise ValueError(f"too short: {t_total} frames for a {self.length}-frame clip")
        start = 0 if self.split == "val" else int(rng.integers(0, t_total - self.length + 1))
        sl = slice(start, start + self.length)
        h, w = self.size
        images = []
        for p in frames[sl]:
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"unreadable frame {p.name}")
            if images and img.shape != images[0].shape:
                raise ValueError(f"frame size changes at {p.name}")
            images.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        src_hw = images[0].shape[:2]
        video = resize_frames(np.stack(images), (h, w))
        xy = coords[:, sl] + (0.5 if self.pixel_centre else 0.0)
        tracks = scale_points(xy, src_hw, (h, w)).astype(np.float32)
        occ = occluded[:, sl] | ~inside_view(tracks, (h, w))  # outside the frame, or non-finite
        idx, query = sample_training_queries(tracks, occ, self.num_points, rng, self.p_first, pad=True)
        if len(idx) == 0:
            raise ValueError(f"no track visible in frames {start}..{start + self.length - 1}")
        return LabeledClip(video, tracks[idx], occ[idx], query, source=f"{seq_dir}@{start}")

    def __iter__(self) -> Iterator[LabeledClip]:
        self.refresh_reader()  # a DataLoader worker's copy gets its own slot
        while True:
            order = self.order(self.epoch)
            if self.pos >= len(order):
                if all(s in self._bad for s in self.sequences):
                    raise ValueError(f"KubricSource: every {self.split!r} sequence under {self.root} is unreadable")
                self.epoch, self.pos = self.epoch + 1, 0
                continue
            k = int(order[self.pos])
            rng = self._clip_rng(self.epoch, self.pos, k)
            self.pos += 1
            name = self.sequences[k]
            if name in self._bad:
                continue
            try:
                clip = self.read_clip(name, rng)
            except ValueError as e:
                # a window with no usable track is a property of the sample, not the sequence
                if not str(e).startswith("no track visible"):
                    self._bad.add(name)
                self.skips.skip(f"{self.root / name}", str(e))
                continue
            yield clip

    def state_dict(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "pos": self.pos, "bad": sorted(self._bad), "skips": self.skips.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.epoch, self.pos = int(state["epoch"]), int(state["pos"])
        self._bad = set(state.get("bad", []))
        if "skips" in state:
            self.skips.load_state_dict(state["skips"])
