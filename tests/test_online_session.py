"""model.online: queries added and removed mid-stream, against from-start runs, on a tiny random model.

Exact parts (module docstring of model.online) are asserted to float rounding; approximate parts within
bounds a few times what this model and clip measure (see the comments), so a regression shows.
"""

import numpy as np
import pytest
import torch

from model import TAPNext
from model.tracker import Tracker


def tiny(seed=1):
    torch.manual_seed(seed)
    return TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=2).eval()


FRAMES = np.random.default_rng(0).integers(0, 255, (10, 48, 80, 3), dtype=np.uint8)
A = np.array([[0, 10, 10], [2, 40, 30]], np.float32)  # (t, x, y) input px; one with a later query frame
N = np.array([[4, 60, 20], [6, 25, 40]], np.float32)  # added at frame 4 (one of them for a later frame)
T_ADD = 4


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def runs():
    """(tracker, track(A), track(A + N) with N's query frames given at frame 0). The official decoding: the
    tests measure the network's own cross-talk, which decode="motion" would hide."""
    tr = Tracker(tiny(), decode="axis")
    return tr, tr.track(FRAMES, A), tr.track(FRAMES, np.concatenate([A, N]))


def run(session, add=None, remove=None, at=T_ADD, passive=False):
    """Per-frame StepResults of a session, adding/removing at frame `at`."""
    out = []
    for i, f in enumerate(FRAMES):
        if i == at and add is not None:
            session.add_queries(add, passive=passive)
        if i == at and remove is not None:
            session.remove_queries(remove)
        out.append(session.step(f))
    return out


def tracks(steps, ids):
    return np.stack([np.stack([s.tracks[list(s.ids).index(i)] for s in steps]) for i in ids])  # [Q, T, 2]


def gap(a, b):
    return float(np.abs(a - b).max())


def test_unknown_tubes_share_one_state_bit_for_bit():
    m = tiny()
    q = torch.tensor([[[0, 10.0, 12.0], [5, 20.0, 3.0], [6, 7.0, 7.0], [2**40, 16.0, 16.0]]])
    v = torch.from_numpy(FRAMES[:5, :32, :32]).float()[None] / 127.5 - 1
    state, hw = None, 16
    with torch.no_grad():
        for t in range(5):
            state = m(v[:, t:t + 1], q if state is None else None, state)[3]
            for c in state.hidden_state:  # tubes 1..3 have only ever seen the unknown token
                for s in (c.rg_lru_state, c.conv1d_state):
                    assert torch.equal(s[hw + 1], s[hw + 2]) and torch.equal(s[hw + 1], s[hw + 3])


def test_hidden_points_change_nothing_else():
    m = tiny()
    v = torch.from_numpy(FRAMES[:6, :32, :32]).float()[None] / 127.5 - 1
    q = torch.tensor([[[0, 10.0, 12.0], [3, 20.0, 3.0], [1, 7.0, 7.0]]])
    with torch.no_grad():
        two = m(v, q[:, :2])[0]
        hidden = m(v, q, hidden_points=torch.tensor([[False, False, True]]))[0]
        seen = m(v, q)[0]
    assert gap(hidden[:, :, :2].numpy(), two.numpy()) <= 1e-5  # exact up to rounding
    assert gap(seen[:, :, :2].numpy(), two.numpy()) > 1e-3  # a seen point does change the others


def test_session_without_additions_is_track(runs):
    tr, base, _ = runs
    for template in (True, False):
        steps = run(tr.session(A, template=template))
        assert gap(tracks(steps, [0, 1]), base.tracks) <= 1e-5
        assert np.array_equal(np.stack([s.visible for s in steps], 1), base.visible)


def test_reserved_tubes_make_additions_exact(runs):
    tr, _, ref = runs
    s = tr.session(A, reserve=2, template=False)
    steps = run(s, add=N)  # ids 2, 3 take the reserves
    got = tracks(steps[T_ADD:], [0, 1, 2, 3])
    assert np.array_equal(got, ref.tracks[:, T_ADD:])  # same tokens, same order: bit for bit
    steps = run(tr.session(A, reserve=2), add=N)  # with the hidden template too: exact up to rounding
    assert gap(tracks(steps[T_ADD:], [0, 1, 2, 3]), ref.tracks[:, T_ADD:]) <= 1e-4


def test_template_addition_exact_before_and_close_after(runs):
    tr, base, ref = runs
    s = tr.session(A)
    steps = run(s, add=N)
    assert [x.ids.tolist() for x in steps[T_ADD - 1:T_ADD + 1]] == [[0, 1], [0, 1, 2, 3]]
    assert np.array_equal(tracks(steps[:T_ADD], [0, 1]), base.tracks[:, :T_ADD])  # no replay, no change before
    after = tracks(steps[T_ADD:], [0, 1, 2, 3])
    # approximate: measured 2.8e-4 px (new) and 3.1e-4 px (originals) against the from-start run here,
    # while the originals with vs without the new points differ by 37 px (this model's own cross-talk)
    assert gap(after[2:], ref.tracks[2:, T_ADD:]) < 3e-3
    assert gap(after[:2], ref.tracks[:2, T_ADD:]) < 3e-3
    assert gap(after[:2], base.tracks[:, T_ADD:]) > 1.0


def test_passive_addition_leaves_the_others_unchanged(runs):
    tr, base, ref = runs
    steps = run(tr.session(A), add=N, passive=True)
    # every frame, exact up to rounding: a few float32 ulps at these coordinates (one ulp at 128-256 px is
    # 1.5e-5; the old bound of 1e-5 was below one ulp, and this machine measures 1.53e-5 on main too)
    assert gap(tracks(steps, [0, 1]), base.tracks) <= 6e-5
    # the new tracks are not seen by the image tokens, unlike in the from-start run: measured 21 px here
    assert gap(tracks(steps[T_ADD:], [2, 3]), ref.tracks[2:, T_ADD:]) < 60


def test_add_before_the_first_frame_is_the_same_as_at_the_start(runs):
    tr, base, _ = runs
    s = tr.session()
    assert s.add_queries(A).tolist() == [0, 1] and s.ids.tolist() == [0, 1]
    assert gap(tracks(run(s), [0, 1]), base.tracks) <= 1e-5


def test_remove_frees_state_and_stays_close_to_a_run_without(runs):
    tr, without, with_all = runs
    s = tr.session(np.concatenate([A, N]))
    steps = run(s, remove=[2, 3], at=5)
    assert steps[4].ids.tolist() == [0, 1, 2, 3] and steps[5].ids.tolist() == [0, 1]
    assert s._state.hidden_state[0].rg_lru_state.shape[0] == 16 + 2 + 1  # image tubes, 2 tracks, template
    assert gap(tracks(steps[:5], [0, 1]), with_all.tracks[:2, :5]) <= 1e-5
    # approximate: the state remembers the removed points; measured 1.4e-4 px at the next frame and
    # 2.4e-4 px at the last (10 px while they were there)
    assert gap(tracks(steps[:5], [0, 1]), without.tracks[:, :5]) > 1.0
    assert gap(tracks(steps[5:], [0, 1]), without.tracks[:, 5:]) < 3e-3
    s.remove_queries([0, 1])
    assert s.step(FRAMES[0]).tracks.shape == (0, 2)
    s.add_queries([[s.next_frame, 5, 5]])
    assert s.step(FRAMES[1]).ids.tolist() == [4]


def test_session_errors_and_support_grid():
    tr = Tracker(tiny(), support_grid=2)
    s = tr.session(A)
    s.step(FRAMES[0])
    with pytest.raises(ValueError, match="before the next frame"):
        s.add_queries([[0, 5, 5]])
    with pytest.raises(ValueError, match="no track with id 7"):
        s.remove_queries([7])
    with pytest.raises(ValueError, match="frame size changed"):
        s.step(FRAMES[1, :40])
    assert s.step(FRAMES[1]).ids.tolist() == [0, 1]  # support points are tracked, not returned
    lone = Tracker(tiny()).session(A[:1], template=False)
    lone.step(FRAMES[0])
    with pytest.raises(ValueError, match="no unknown-token tube"):
        lone.add_queries([[1, 5, 5]])


def test_bundled_model_on_real_footage(shared_videos):
    from model.tracker import grid_points, iter_video_frames
    from model.weights import SMALL_SYNTHETIC, load_model

    if not SMALL_SYNTHETIC.is_file():
        pytest.skip("bundled model absent")
    frames = np.stack([f for _, f in zip(range(16), iter_video_frames(shared_videos / "cat.mp4"))])
    tr = Tracker(load_model()[0])
    a = grid_points(frames.shape[1:3], 3, margin=40)
    n = np.array([[8, 100, 200], [8, 250, 300], [11, 180, 120]], np.float32)
    base, ref = tr.track(frames, a), tr.track(frames, np.concatenate([a, n]))
    s = tr.session(a)
    out = [s.step(f) for f in frames[:8]]
    s.add_queries(n)
    out += [s.step(f) for f in frames[8:]]
    got = np.stack([o.tracks for o in out[8:]], 1)
    assert np.array_equal(np.stack([o.tracks for o in out[:8]], 1), base.tracks[:, :8])
    d_new = np.linalg.norm(got[9:] - ref.tracks[9:, 8:], axis=-1)
    d_old = np.linalg.norm(got[:9] - ref.tracks[:9, 8:], axis=-1)
    # measured here: median 0.0026 px (new, max 0.005) and 0.027 px (originals, max 5.3) against the
    # reference with ego-robust.pt, 0.031 px (new) with ego-long.pt, the default since session 12; over whole
    # clips bench/midstream_bench.py gives medians 0.04-0.07 px and 0.12-0.5 px
    assert np.median(d_new) < 0.1 and np.median(d_old) < 0.3


def test_a_model_in_training_mode_tracks_in_eval_mode_and_stays_in_training_mode(runs):
    tr, base, _ = runs
    model = tiny()
    model.train()
    tr2 = Tracker(model, decode="axis")
    res = tr2.track(FRAMES, A)
    assert model.training  # put back as it was
    assert np.array_equal(res.tracks, base.tracks) and np.array_equal(res.visible, base.visible)
    steps = run(tr2.session(A))
    assert model.training and gap(tracks(steps, [0, 1]), base.tracks) <= 1e-5
