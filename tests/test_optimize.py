"""The shared least-squares machinery: the LM loop, block-sparse normal equations (checked against
a dense Jacobian by finite differences, shared and fixed blocks, the sparse solve), robust pieces."""

from __future__ import annotations

import numpy as np
import pytest

from stitcher.errors import InputError
from stitcher.geometry import optimize
from stitcher.geometry.optimize import (
    BlockSparseProblem,
    Linearization,
    LMOptions,
    huber_weights,
    levenberg_marquardt,
    location_sigma,
)


def test_lm_fits_a_nonlinear_model_exactly():
    """y = a·exp(b·t) + c from a far start."""
    t = np.linspace(0, 2, 40)
    truth = np.array([2.0, -1.3, 0.5])
    y = truth[0] * np.exp(truth[1] * t) + truth[2]

    def evaluate(x):
        e = np.exp(x[1] * t)
        r = x[0] * e + x[2] - y
        J = np.c_[e, x[0] * t * e, np.ones_like(t)]
        return Linearization(r @ r, (J.T @ J, J.T @ r))

    res = levenberg_marquardt(np.array([1.0, 0.0, 0.0]), evaluate, LMOptions(max_iterations=100))
    assert res.reason == "converged" and np.allclose(res.x, truth, atol=1e-6)
    assert res.cost < 1e-12 < res.cost_initial


def test_lm_never_leaves_a_point_it_cannot_improve_and_skips_an_undefined_start():
    calls = []

    def evaluate(x):  # undefined (None) away from the start: every step is rejected
        calls.append(x.copy())
        if len(calls) > 1:
            return None
        return Linearization(1.0, (np.eye(2), np.ones(2)))

    res = levenberg_marquardt(np.zeros(2), evaluate, LMOptions(max_iterations=50, max_damping=1e3))
    assert np.array_equal(res.x, np.zeros(2)) and res.cost == 1.0 and res.reason == "converged"
    assert levenberg_marquardt(np.zeros(2), lambda x: None).reason == "skipped"


@pytest.mark.parametrize("kw, said", [({"max_iterations": -1}, "max_iterations=-1"), ({"damping": 0}, "damping=0"),
                                      ({"rel_tol": float("nan")}, "rel_tol=nan"), ({"model_stop": 1}, "model_stop=1"),
                                      ({"damping": 10.0, "max_damping": 1.0}, "max_damping=1.0 is below damping=10.0")])
def test_lm_options_are_checked(kw, said):
    with pytest.raises(InputError, match=said):
        LMOptions(**kw)


def _toy_problem(shared_scale: bool, dense_max: int = optimize.DENSE_MAX):
    """Blocks: points p_k (2 each, block 0 fixed) and one or two scale blocks (1 each).  Edge
    (a, b) has residuals s·p_b − p_a − d for observed offsets d: each edge touches two point
    blocks and a scale block, which several edges share."""
    rng = np.random.default_rng(0)
    n = 5
    p = rng.normal(size=(n, 2))
    scale = [1.3] if shared_scale else [1.3, 0.7]
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 2), (1, 4)]
    rows, slots, d = [], [], []
    for e, (a, b) in enumerate(edges):
        m = 3 + e % 2
        s = scale[0] if shared_scale else scale[e % 2]
        d.append(s * p[b] - p[a] + rng.normal(0, 0.01, (m, 2)))
        slots.append([a, b, n + (0 if shared_scale else e % 2)])
        rows.append(m)
    bounds = np.cumsum([0] + rows)
    D = np.concatenate(d)
    edge = np.repeat(np.arange(len(edges)), rows)
    sl = np.array(slots)

    def residuals(params, jacobian):
        P = np.stack(params[:n])
        s = np.array([params[k][0] for k in sl[edge, 2]])
        r = s[:, None] * P[sl[edge, 1]] - P[sl[edge, 0]] - D
        if not jacobian:
            return r, None
        M = len(D)
        Ja = np.broadcast_to(-np.eye(2), (M, 2, 2)).copy()
        Jb = s[:, None, None] * np.eye(2)
        Js = P[sl[edge, 1]][:, :, None]
        return r, [Ja, Jb, Js]

    sizes = [2] * n + [1] * len(scale)
    fixed = [True] + [False] * (n - 1) + [False] * len(scale)
    start = np.concatenate([p[0], (p[1:] + 0.3).ravel(), np.ones(len(scale))])
    return BlockSparseProblem(sizes, fixed, sl, bounds, residuals, dense_max=dense_max), start


@pytest.mark.parametrize("shared", [True, False])
@pytest.mark.parametrize("sparse", [False, True])
def test_block_normal_equations_equal_the_dense_jacobian(shared, sparse):
    prob, full = _toy_problem(shared, dense_max=0 if sparse else optimize.DENSE_MAX)
    w = np.linspace(0.5, 2.0, prob.bounds[-1])
    JtJ, g = prob.normal_equations(prob.unpack(full), w[:, None])
    JtJ = JtJ.toarray() if sparse else JtJ
    # dense Jacobian of the weighted residuals by central differences over the free parameters
    x0 = full[prob.free_index]

    def res(x):
        r, _ = prob.residuals(prob.unpack(prob.with_free(full, x)), False)
        return (r * w[:, None]).ravel()

    J = np.stack([(res(x0 + h) - res(x0 - h)) / 2e-6 for h in np.eye(len(x0)) * 1e-6], axis=1)
    assert np.allclose(JtJ, J.T @ J, atol=1e-6) and np.allclose(g, J.T @ res(x0), atol=1e-6)


@pytest.mark.parametrize("sparse", [False, True])
def test_block_problem_solves_and_keeps_fixed_blocks(sparse):
    prob, start = _toy_problem(True, dense_max=0 if sparse else optimize.DENSE_MAX)
    full, res = prob.solve(start, LMOptions(max_iterations=50))
    assert np.array_equal(full[:2], start[:2]), "the fixed block stays"
    assert res.cost < 0.01 * res.cost_initial
    assert np.median(prob.errors(full)) < 0.05  # the 0.01 noise of the observations


def test_edges_without_rows_are_refused():
    with pytest.raises(ValueError, match="at least one residual row"):
        BlockSparseProblem([1, 1], [False, False], [[0, 1], [1, 0]], [0, 3, 3], lambda p, j: (None, None))


def test_huber_weights_and_location_sigma():
    z = np.array([0.5, 1.0, 4.0])
    assert np.allclose(huber_weights(z, 1.0), [1.0, 1.0, 0.5])
    rng = np.random.default_rng(3)
    size2 = rng.uniform(0, 400, 20000)
    sigma_true = np.sqrt(0.04 + 0.002 * size2)
    e = np.hypot(*(rng.normal(size=(2, 20000)) * sigma_true / np.sqrt(2)))  # lengths of 2-D errors
    got = location_sigma(e, size2)
    assert np.median(np.abs(got / sigma_true - 1)) < 0.1, "the variance model a + b·size² is recovered"
    flat = location_sigma(e, np.zeros_like(size2))
    assert np.ptp(flat) == 0, "without sizes: one sigma for all"
