"""RatioMixer (pure per-step draws, exact resume) and batched/collate."""

from __future__ import annotations

import numpy as np
import pytest

from bootstap.data.core.mix import RatioMixer, batched, collate
from bootstap.data.labeled.synthetic import SyntheticConfig, SyntheticRealSource, SyntheticSource, target_domain_config
from bootstap.data.core.types import Clip, ClipSource, SkipLog


class Counter:
    """A minimal resumable source: yields (tag, i)."""

    def __init__(self, tag: str) -> None:
        self.tag, self.i, self.skips = tag, 0, SkipLog(tag)

    def __iter__(self):
        while True:
            self.i += 1
            yield (self.tag, self.i - 1)

    def state_dict(self):
        return {"i": self.i}

    def load_state_dict(self, s):
        self.i = s["i"]


def test_ratio_is_respected_and_pure():
    m = RatioMixer({"real": Counter("r"), "syn": Counter("s")}, ratio=0.25, seed=7)
    assert isinstance(m, ClipSource)
    it = iter(m)
    names = [next(it)[0] for _ in range(4000)]
    assert abs(names.count("real") / 4000 - 0.25) < 0.03
    again = RatioMixer({"real": Counter("r"), "syn": Counter("s")}, ratio=0.25, seed=7)
    assert [again.choose(s) for s in range(4000)] == names
    other = RatioMixer({"real": Counter("r"), "syn": Counter("s")}, ratio=0.25, seed=8)
    assert [other.choose(s) for s in range(200)] != names[:200]
    # each source advances only when drawn
    assert m.sources["real"].i == names.count("real") and m.sources["syn"].i == names.count("syn")


def test_schedule_and_weights():
    m = RatioMixer({"a": Counter("a"), "b": Counter("b")}, ratio=lambda step: 1.0 if step < 50 else 0.0)
    assert {m.choose(s) for s in range(50)} == {"a"} and {m.choose(s) for s in range(50, 150)} == {"b"}
    m3 = RatioMixer({"a": Counter("a"), "b": Counter("b"), "c": Counter("c")}, ratio={"a": 3, "c": 1})
    picks = [m3.choose(s) for s in range(2000)]
    assert "b" not in picks and abs(picks.count("a") / 2000 - 0.75) < 0.04
    np.testing.assert_allclose(m3.weights(0), [0.75, 0.0, 0.25])
    with pytest.raises(ValueError, match="exactly two"):
        RatioMixer({"a": Counter("a"), "b": Counter("b"), "c": Counter("c")}, ratio=0.5)
    with pytest.raises(ValueError, match="unknown sources"):
        RatioMixer({"a": Counter("a")}, ratio={"z": 1.0})
    with pytest.raises(ValueError, match="step 3"):
        RatioMixer({"a": Counter("a"), "b": Counter("b")}, ratio=lambda s: 2.0 if s == 3 else 0.5).weights(3)


def make_mixer():
    syn = SyntheticSource(SyntheticConfig(height=32, width=32, length=4, num_layers=1, num_points=8), seed=1)
    real = SyntheticRealSource(target_domain_config(32, 32, 4), seed=2)
    return RatioMixer({"real": batched(real, 2), "syn": batched(syn, 3)}, ratio=0.5, seed=3)


def test_resume_next_batches_identical():
    m = make_mixer()
    it = iter(m)
    for _ in range(5):
        next(it)
    state = m.state_dict()
    expect = [next(it) for _ in range(5)]
    fresh = make_mixer()
    fresh.load_state_dict(state)
    got = [x for _, x in zip(range(5), iter(fresh))]
    assert [n for n, _ in expect] == [n for n, _ in got] and len({n for n, _ in expect}) == 2
    for (name, a), (_, b) in zip(expect, got):
        key = "frames" if name == "real" else "video"
        np.testing.assert_array_equal(a[key], b[key])
        assert a["source"] == b["source"]
    with pytest.raises(ValueError, match="no state for sources"):
        make_mixer().load_state_dict({"step": 0, "sources": {"real": {}}})


def test_collate_batches_and_shape_errors():
    syn = SyntheticSource(SyntheticConfig(height=32, width=32, length=4, num_layers=1, num_points=8))
    b = next(iter(batched(syn, 3)))
    assert b["video"].shape == (3, 4, 32, 32, 3) and b["tracks"].shape == (3, 8, 4, 2)
    assert b["query_points"].shape == (3, 8, 3) and len(b["source"]) == 3
    clips = [Clip(np.zeros((4, 8, 8, 3), np.uint8), np.arange(4.0), "a"),
             Clip(np.zeros((4, 8, 8, 3), np.uint8), np.arange(4.0) + 1, "b", start=1.0,
                  valid=np.array([True, True, False, False]))]
    out = collate(clips)
    assert out["valid"].tolist() == [[True] * 4, [True, True, False, False]]
    np.testing.assert_array_equal(out["start"], [0.0, 1.0])
    with pytest.raises(ValueError, match="'frames' has different shapes"):
        collate([clips[0], Clip(np.zeros((4, 8, 9, 3), np.uint8), np.arange(4.0), "c")])
    with pytest.raises(ValueError, match="batch_size"):
        batched(syn, 0)
