"""The refinement's smoothing (RefineConfig.smooth): the Gaussian against OpenCV's, padded clips smoothed as alone,
and under sensor noise the matches it gives against those on the raw frames."""

import cv2
import numpy as np
import pytest
import torch

from model.refine import RefineConfig, pad_views, refine_tracks, smooth


@pytest.mark.parametrize("sigma", [0.6, 1.3])
def test_smooth_is_opencvs_gaussian_with_edge_pixels_repeated(sigma):
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, (3, 37, 50)).astype(np.float32)
    r = int(np.ceil(3 * sigma))
    want = np.stack([cv2.GaussianBlur(f, (2 * r + 1, 2 * r + 1), sigma, borderType=cv2.BORDER_REPLICATE) for f in img])
    got = smooth(torch.from_numpy(img), sigma).numpy()
    assert np.abs(got - want).max() < 1e-3
    assert torch.equal(smooth(torch.from_numpy(img), 0.0), torch.from_numpy(img))


def test_a_padded_clip_smooths_as_it_does_alone():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (4, 30, 40), dtype=np.uint8)
    b = rng.integers(0, 256, (4, 22, 31), dtype=np.uint8)
    frames, hw = pad_views([a, b])
    both = smooth(frames, 0.6)
    alone = smooth(torch.from_numpy(b), 0.6)
    assert torch.equal(both[1, :, :22, :31], alone)  # the same to the bit: every pixel sums its slices alike


def _noisy_clip(seed, t=12, h=96, w=128, noise=10.0, contrast=12.0):
    """A low-contrast texture (std 12 grey levels) translating 1.3 / 0.7 px a frame under sensor noise (std 10,
    new in every frame); a 6 x 8 grid of queries; the network's points the truth + 2 px noise."""
    rng = np.random.default_rng(seed)
    big = cv2.GaussianBlur(rng.normal(0, 1, (h + 80, w + 80)).astype(np.float32), (0, 0), 2.0)
    big = 128 + contrast * big / big.std()
    step = np.float32([1.3, 0.7])
    frames = [cv2.warpAffine(big, np.float32([[1, 0, -40 + k * step[0]], [0, 1, -40 + k * step[1]]]), (w, h),
                             flags=cv2.INTER_CUBIC) + rng.normal(0, noise, (h, w)) for k in range(t)]
    grid = np.stack(np.meshgrid(np.linspace(20, w - 20, 8), np.linspace(20, h - 20, 6)), -1).reshape(-1, 2)
    truth = grid[None] + (np.arange(t)[:, None] * step)[:, None]
    net = truth + rng.normal(0, 2.0, truth.shape)
    queries = np.concatenate([np.zeros((len(grid), 1)), grid], 1)
    return [torch.tensor(np.asarray(x), dtype=torch.float32) for x in (np.stack(frames), queries, truth, net)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_under_noise_the_smoothed_match_is_closer_and_scores_higher(seed):
    frames, queries, truth, net = _noisy_clip(seed)
    res = {}
    for s in (0.0, 0.6):
        out, score = refine_tracks(frames[None], net[None], queries[None], RefineConfig(kind="zncc", smooth=s))
        res[s] = ((out[0, 1:] - truth[1:]).norm(dim=-1).median().item(), score[0, 1:].median().item())
    (e_raw, s_raw), (e_smooth, s_smooth) = res[0.0], res[0.6]
    assert e_smooth < 0.85 * e_raw, res  # measured 0.30 -> 0.22, 0.27 -> 0.22, 0.27 -> 0.21 px
    assert s_smooth > s_raw + 0.1, res  # the true match's ZNCC: 0.70 -> 0.85 (seed 0)
    assert s_smooth < 0.95  # still noisy: the score says so


@pytest.mark.parametrize("v", [-0.1, 9.0])
def test_smooth_is_checked(v):
    with pytest.raises(ValueError, match=r"refine.smooth must lie in \[0, 8\]"):
        RefineConfig(smooth=v)
