"""Unit tests of the estimation primitives against exact ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from datasets_synth.correspondences import random_homography
from datasets_synth.metrics import grid_distance
from stitcher.errors import DegenerateError
from stitcher.geometry.homography import (
    apply_homography,
    dlt,
    hartley_normalize,
    refine_lm,
    sampson_error,
    solve_minimal,
    symmetric_transfer_error,
    transfer_error,
)

#: The synthetic correspondences' image size (datasets_synth.correspondences' default).
SIZE = (1000, 1000)


def _pair(n=40, seed=0, noise=0.0):
    rng = np.random.default_rng(seed)
    H = random_homography(rng)
    src = rng.uniform(0, 999, (n, 2))
    dst = apply_homography(H, src) + rng.normal(0, noise, (n, 2)) if noise else apply_homography(H, src)
    return H, src, dst


def test_hartley_normalize_properties():
    rng = np.random.default_rng(1)
    p = rng.uniform(100, 900, (50, 2))
    n, T = hartley_normalize(p)
    assert np.allclose(n.mean(0), 0, atol=1e-12)
    assert np.isclose(np.linalg.norm(n, axis=1).mean(), np.sqrt(2))
    assert np.allclose(apply_homography(T, p), n)


def test_hartley_normalize_coincident_points_reported():
    with pytest.raises(DegenerateError, match="coincide"):
        hartley_normalize(np.full((10, 2), 3.5))


@pytest.mark.parametrize("seed", range(5))
def test_dlt_exact_recovery(seed):
    H, src, dst = _pair(seed=seed)
    Hd = dlt(src, dst)
    assert Hd[2, 2] == 1.0
    assert grid_distance(Hd, H, SIZE) < 1e-9


def test_dlt_weights_ignore_zero_weighted_outliers():
    H, src, dst = _pair(n=30)
    dst = dst.copy()
    dst[:5] += 100.0
    w = np.ones(30)
    w[:5] = 0.0
    assert grid_distance(dlt(src, dst, w), H, SIZE) < 1e-8
    assert grid_distance(dlt(src, dst), H, SIZE) > 1.0


def test_dlt_collinear_raises():
    x = np.linspace(0, 100, 10)
    src = np.stack([x, 2 * x + 1], 1)
    with pytest.raises(DegenerateError):
        dlt(src, src + 5)


def test_minimal_solver_matches_exact_and_is_batched():
    rng = np.random.default_rng(3)
    Hs_true = [random_homography(rng) for _ in range(50)]
    src = rng.uniform(0, 999, (50, 4, 2))
    dst = np.stack([apply_homography(H, s) for H, s in zip(Hs_true, src)])
    Hs, valid = solve_minimal(src, dst)
    assert Hs.shape == (50, 3, 3) and valid.dtype == bool
    for H, Ht, v in zip(Hs, Hs_true, valid):
        if v:
            assert grid_distance(H / H[2, 2], Ht, SIZE) < 1e-6
    assert valid.mean() > 0.9  # random 4-point samples are rarely degenerate


def test_minimal_solver_flags_collinear_and_orientation():
    src = np.array([[[0, 0], [1, 0], [2, 0], [0, 1]], [[0, 0], [1, 0], [1, 1], [0, 1]]], float)
    dst_ok = src[1] * 2 + 3
    # second sample: swap two dst points so that the triangles flip orientation inconsistently
    dst_bad = dst_ok[[0, 1, 3, 2]]
    _, valid = solve_minimal(src, np.stack([src[0] * 2, dst_bad]))
    assert not valid[0], "three collinear points in src must be flagged"
    assert not valid[1], "a 'twisted' quadrilateral cannot come from a homography"
    _, valid_ok = solve_minimal(src[1:], dst_ok[None])
    assert valid_ok[0]


def test_residuals_shapes_and_values():
    H, src, dst = _pair(n=20)
    dst_noisy = dst.copy()
    dst_noisy[:, 0] += 3.0  # every point off by 3 px in x
    e = transfer_error(H, src, dst_noisy)
    assert e.shape == (20,) and np.allclose(e, 9.0)
    stack = np.stack([H, H])
    assert transfer_error(stack, src, dst_noisy).shape == (2, 20)
    s = symmetric_transfer_error(H, src, dst)
    assert np.allclose(s, 0, atol=1e-12)
    assert (symmetric_transfer_error(H, src, dst_noisy) > 9.0 - 1e-9).all()


def test_sampson_error_for_translation_is_half_the_squared_offset():
    # For a pure translation the Sampson error is exact: the offset is split between the images.
    H = np.array([[1, 0, 10], [0, 1, -4], [0, 0, 1]], float)
    src = np.random.default_rng(0).uniform(0, 100, (10, 2))
    dst = src + [10, -4] + [2.0, 0.0]
    assert np.allclose(sampson_error(H, src, dst), 2.0)  # 2² / 2


def test_refine_lm_reduces_cost_and_improves_accuracy():
    rng = np.random.default_rng(5)
    H = random_homography(rng)
    src = rng.uniform(0, 999, (200, 2))
    dst = apply_homography(H, src) + rng.normal(0, 1.0, (200, 2))
    # a deliberately perturbed start
    H0 = H.copy()
    H0[0, 2] += 3.0
    H0[2, 0] += 2e-6
    res = refine_lm(H0, src, dst)
    assert res.cost_final < res.cost_initial
    assert res.reason in {"converged", "max_iterations"}
    assert res.H[2, 2] == 1.0
    assert grid_distance(res.H, H, SIZE) < 0.3 < grid_distance(H0, H, SIZE)


def test_refine_lm_exact_data_stays_exact():
    H, src, dst = _pair(n=30)
    res = refine_lm(H, src, dst)
    assert grid_distance(res.H, H, SIZE) < 1e-9


def test_symmetric_jacobian_matches_finite_differences():
    from stitcher.geometry.homography.refinement import _sym_residuals_and_jacobian

    rng = np.random.default_rng(7)
    src = rng.normal(size=(15, 2))
    dst = src * 1.1 + 0.2 + rng.normal(0, 0.01, (15, 2))
    h = np.array([1.1, 0.05, 0.2, -0.03, 1.08, 0.18, 0.01, -0.02])
    st, dt = np.ascontiguousarray(src.T), np.ascontiguousarray(dst.T)
    J = np.zeros((9, 4, 15))  # the function writes only the structurally non-zero entries
    r0 = _sym_residuals_and_jacobian(h, st, dt, J)
    eps = 1e-7
    for k in range(8):
        hp = h.copy()
        hp[k] += eps
        rp = _sym_residuals_and_jacobian(hp, st, dt, np.zeros((9, 4, 15)))
        assert np.allclose((rp - r0) / eps, J[k], atol=1e-5), k
