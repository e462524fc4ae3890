"""Tracker losses: Tversky, soft Dice, distance (wide basin) and the stereo sum."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tracking.losses import distance_loss, distance_weights, soft_dice_loss, stereo_loss, tversky_loss


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def test_tversky_hand_computed():
    m = _t([[1.0, 1.0], [0.0, 0.5]])
    s = _t([[1.0, 0.0], [1.0, 0.5]])
    # |MS| = 1 + 0.25 = 1.25; |M(1-S)| = 1 + 0.25 = 1.25; |(1-M)S| = 1 + 0.25 = 1.25
    want = 1.0 - 1.25 / (1.25 + 0.7 * 1.25 + 0.3 * 1.25 + 1e-6)
    assert float(tversky_loss(m, s)) == pytest.approx(want, abs=1e-12)
    want_ab = 1.0 - 1.25 / (1.25 + 0.2 * 1.25 + 0.9 * 1.25 + 1e-3)
    assert float(tversky_loss(m, s, alpha=0.2, beta=0.9, eps=1e-3)) == pytest.approx(want_ab, abs=1e-12)


def test_tversky_matches_literal_formula_and_gradient():
    rng = np.random.default_rng(0)
    m = torch.tensor(rng.uniform(size=(7, 9)), requires_grad=True)
    s = _t(rng.uniform(size=(7, 9)))

    def literal(mm):
        tp = (mm * s).sum()
        return 1 - tp / (tp + 0.7 * (mm * (1 - s)).sum() + 0.3 * ((1 - mm) * s).sum() + 1e-6)

    assert tversky_loss(m, s).item() == pytest.approx(literal(m).item(), abs=1e-12)
    assert torch.autograd.gradcheck(lambda mm: tversky_loss(mm, s), (m,))
    g1 = torch.autograd.grad(tversky_loss(m, s), m)[0]
    g2 = torch.autograd.grad(literal(m), m)[0]
    torch.testing.assert_close(g1, g2, rtol=1e-10, atol=1e-12)


def test_dice_hand_computed_and_gradient():
    m = _t([[1.0, 1.0], [0.0, 0.5]])
    s = _t([[1.0, 0.0], [1.0, 0.5]])
    # 1 - 2 * 1.25 / (2.5 + 2.5)
    assert float(soft_dice_loss(m, s, eps=0.0)) == pytest.approx(0.5, abs=1e-12)
    rng = np.random.default_rng(1)
    mm = torch.tensor(rng.uniform(size=(5, 6)), requires_grad=True)
    ss = _t(rng.uniform(size=(5, 6)))
    assert torch.autograd.gradcheck(lambda x: soft_dice_loss(x, ss), (mm,))
    # Dice is Tversky with alpha = beta = 1/2
    assert soft_dice_loss(mm, ss).item() == pytest.approx(tversky_loss(mm, ss, 0.5, 0.5, 0.5e-6).item(), abs=1e-12)


def test_zero_for_identical_binary_masks():
    rng = np.random.default_rng(2)
    b = _t(rng.uniform(size=(12, 10)) > 0.5)
    assert abs(float(tversky_loss(b, b))) < 1e-6
    assert abs(float(soft_dice_loss(b, b))) < 1e-6
    # disjoint: loss 1
    assert float(tversky_loss(b, 1 - b)) == pytest.approx(1.0)
    assert float(soft_dice_loss(b, 1 - b)) == pytest.approx(1.0)


def test_symmetry():
    rng = np.random.default_rng(3)
    m = _t(rng.uniform(size=(6, 8)))
    s = _t(rng.uniform(size=(6, 8)))
    # Dice is symmetric; Tversky swaps alpha and beta when swapping its arguments
    assert float(soft_dice_loss(m, s)) == pytest.approx(float(soft_dice_loss(s, m)), abs=1e-12)
    assert float(tversky_loss(m, s, 0.7, 0.3)) == pytest.approx(float(tversky_loss(s, m, 0.3, 0.7)), abs=1e-12)
    # invariant to a common permutation of the pixels
    perm = torch.as_tensor(rng.permutation(48))
    mp, sp = m.reshape(-1)[perm].reshape(6, 8), s.reshape(-1)[perm].reshape(6, 8)
    assert float(tversky_loss(mp, sp)) == pytest.approx(float(tversky_loss(m, s)), abs=1e-12)


def test_tversky_penalises_false_positives_more():
    s = torch.zeros(10, 10, dtype=torch.float64)
    s[2:8, 2:8] = 1.0
    fp = s.clone()
    fp[1, 2:8] = 1.0  # 6 extra pixels
    fn = s.clone()
    fn[2, 2:8] = 0.0  # 6 missing pixels
    assert float(tversky_loss(fp, s)) > float(tversky_loss(fn, s))


def test_distance_weights_and_loss():
    seg = np.zeros((30, 40))
    seg[10:20, 10:20] = 0.9
    w = distance_weights(seg, decay=0.1)
    diag = math.hypot(30, 40)
    assert w.shape == (30, 40) and float(w[15, 15]) == 0.0
    # pixel (row 15, col 25) is 6 px right of the segmented column 19
    assert float(w[15, 25]) == pytest.approx(1 - math.exp(-6 / diag / 0.1), rel=1e-5)
    assert float(w[15, 39]) > float(w[15, 25]) > float(w[15, 21]) > 0
    inside = torch.zeros(30, 40, dtype=torch.float64)
    inside[12:18, 12:18] = 1.0
    assert float(distance_loss(inside, w)) == 0.0
    far = torch.roll(inside, shifts=18, dims=1)
    near = torch.roll(inside, shifts=6, dims=1)
    assert float(distance_loss(far, w)) > float(distance_loss(near, w)) > 0.0
    m = torch.tensor(np.random.default_rng(4).uniform(size=(30, 40)), requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: distance_loss(x, w), (m,))
    assert torch.all(distance_weights(np.zeros((4, 5))) == 1.0)


def test_stereo_loss_sums_views():
    rng = np.random.default_rng(5)
    ml, mr, sl, sr = (_t(rng.uniform(size=(4, 4))) for _ in range(4))
    f = stereo_loss(tversky_loss, [ml, mr], [sl, sr])
    assert float(f) == pytest.approx(float(tversky_loss(ml, sl) + tversky_loss(mr, sr)), abs=1e-12)
    with pytest.raises(ValueError):
        stereo_loss(tversky_loss, [ml], [sl, sr])
