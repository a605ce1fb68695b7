"""Joint refinement of a panorama's geometry over every verified inlier.

The homography model (:func:`refine_homographies`): every image's map to the reference plane,
8 free entries each, refined together so that chains do not drift and loops close.  Both models
share the pieces here: the verified inliers stacked as *directed rows* (each correspondence in
both directions, so that the error is symmetric), the keypoint-size error model, and the
robust reweighting recipe, all solved by :class:`stitcher.optimize.BlockSparseProblem`.

All coordinates are full-resolution pixels (x, y), pixel centres at integers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .optimize import HUBER_K, BlockSparseProblem, LMOptions, huber_weights, location_sigma
from .types import Features, PairGeometry

__all__ = ["DirectedRows", "directed_rows", "robust_solve", "refine_homographies", "HOMOGRAPHY_LM"]

#: Reweighting passes (keypoint-size σ and Huber loss) after the first least-squares solve.
HUBER_PASSES = 2

#: LM settings of the joint homography refinement: at 1e-8 of the cost the maps move by far less
#: than 0.01 px.  The cost is flat along some directions of a wide set's maps (0.1 px on the
#: reference plane for 1e-8 of the cost), where the model's prediction would stop early.
HOMOGRAPHY_LM = LMOptions(max_iterations=20, damping=1e-4, max_damping=1e8, rel_tol=1e-8, model_stop=False)


@dataclass(frozen=True)
class DirectedRows:
    """Verified inliers as residual rows: each pair's correspondences from image i to image j,
    then the same from j to i.

    Attributes
    ----------
    source, target : (E,) int ndarray
        Images of each directed edge (two per pair).
    bounds : (E + 1,) int ndarray
        Edge ``e`` owns rows ``bounds[e]:bounds[e + 1]``.
    x, y : (M, 2) float64 ndarray
        Each row's point in its source image and its partner in its target image.
    size2 : (M,) float64 ndarray
        Sum of the two keypoints' squared sizes (zeros when a detector reports none).
    """

    source: np.ndarray
    target: np.ndarray
    bounds: np.ndarray
    x: np.ndarray
    y: np.ndarray
    size2: np.ndarray

    @property
    def edge_of_row(self) -> np.ndarray:
        return np.repeat(np.arange(len(self.source)), np.diff(self.bounds))


def directed_rows(edges: list[PairGeometry], features: dict[int, Features]) -> DirectedRows:
    """Stack the inliers of ``edges`` (verified pairs) as :class:`DirectedRows`."""
    src, tgt, xs, ys, s2 = [], [], [], [], []
    for e in edges:
        pa = features[e.i].keypoints[e.pairs[:, 0]]
        pb = features[e.j].keypoints[e.pairs[:, 1]]
        sa, sb = features[e.i].sizes, features[e.j].sizes
        if sa is None or sb is None or len(sa) != len(features[e.i]) or len(sb) != len(features[e.j]):
            size2 = np.zeros(len(e.pairs))
        else:
            size2 = sa[e.pairs[:, 0]] ** 2 + sb[e.pairs[:, 1]] ** 2  # the same in both directions
        src += [e.i, e.j]
        tgt += [e.j, e.i]
        xs += [pa, pb]
        ys += [pb, pa]
        s2 += [size2, size2]
    counts = [len(x) for x in xs]
    cat = (lambda a, shape: np.concatenate(a) if a else np.zeros(shape))
    return DirectedRows(np.array(src, np.int64), np.array(tgt, np.int64), np.cumsum([0] + counts).astype(np.int64),
                        cat(xs, (0, 2)), cat(ys, (0, 2)), cat(s2, (0,)))


def robust_solve(
    problem: BlockSparseProblem,
    start: np.ndarray,
    scale: np.ndarray,
    size2: np.ndarray,
    options: LMOptions,
    passes: int = HUBER_PASSES,
) -> tuple[np.ndarray, np.ndarray]:
    """Least squares, then ``passes`` reweighted solves: maximum likelihood needs each
    correspondence weighted by its own location error, which grows with the keypoints' size and
    has a heavy tail besides.

    ``scale`` (M,) or (M, 1) turns each row's residual into pixels of its target image; after the
    first solve the variance model of :func:`~stitcher.optimize.location_sigma` is fitted to the
    residuals and each row weighted by ``1/σ`` and a Huber loss on ``e/σ`` (IRLS).

    Returns the full parameter vector and the final pixel residual lengths (M,).
    """
    full, _ = problem.solve(start, options, scale)
    for _ in range(passes):
        e = problem.errors(full) * np.ravel(scale)
        sigma = location_sigma(e, size2)
        z = e / sigma
        k = HUBER_K * 1.4826 * max(float(np.median(z)), 1e-9)
        w = np.ravel(scale) * (huber_weights(z, k) / sigma)
        full, _ = problem.solve(full, options, w[:, None])
    return full, problem.errors(full) * np.ravel(scale)


def _conditioner(shape: tuple[int, int]) -> np.ndarray:
    """Similarity taking an image's pixels to about [-1, 1]² (for a well-conditioned problem)."""
    h, w = shape
    s = 2.0 / max(h, w)
    return np.array([[s, 0, -s * (w - 1) / 2], [0, s, -s * (h - 1) / 2], [0, 0, 1.0]])


def _transfer_residuals(rows: DirectedRows, members: list[int], X: np.ndarray, Y: np.ndarray) -> Callable:
    """Residual function of the homography model for :class:`BlockSparseProblem`.

    Block m holds the 8 free entries of ``G_m`` (conditioned image m → conditioned reference,
    ``G[2, 2] = 1``); row (a → b, X, Y) has the residual ``π(G_b⁻¹ G_a X) − Y`` in conditioned
    units of image b.  Jacobians: with ``q = G_b⁻¹ G_a X``, ``∂q/∂G_a[k, l] = G_b⁻¹[:, k] X_l``
    and, from ``d(G⁻¹) = −G⁻¹ dG G⁻¹``, ``∂q/∂G_b[k, l] = −G_b⁻¹[:, k] q_l``; then
    ``∂u = (∂q₀₁ − u ∂q₂) / q₂``.
    """
    lut = {m: k for k, m in enumerate(members)}
    sa = np.array([lut[a] for a in rows.source], np.int64)
    tb = np.array([lut[b] for b in rows.target], np.int64)
    edge = rows.edge_of_row

    def residuals(params: list[np.ndarray], jacobian: bool):
        G = np.stack([np.append(p, 1.0).reshape(3, 3) for p in params])
        try:
            Ginv = np.linalg.inv(G)
        except np.linalg.LinAlgError:
            return None, None
        Mt = np.matmul(Ginv[tb], G[sa])[edge]  # (M, 3, 3): source → target, per row
        q = np.einsum("mij,mj->mi", Mt, X)
        inv = 1.0 / q[:, 2]
        u = q[:, :2] * inv[:, None]
        r = u - Y
        if not jacobian:
            return r, None
        Bi = Ginv[tb][edge]  # (M, 3, 3)
        # D[m, c, k] = ∂u_c/∂q through column k of G_b⁻¹: (G_b⁻¹[c, k] − u_c G_b⁻¹[2, k]) / q₂
        D = (Bi[:, :2, :] - u[:, :, None] * Bi[:, 2:3, :]) * inv[:, None, None]
        n = len(X)
        Ja = (D[:, :, :, None] * X[:, None, None, :]).reshape(n, 2, 9)[:, :, :8]
        Jb = (D[:, :, :, None] * -q[:, None, None, :]).reshape(n, 2, 9)[:, :, :8]
        return r, [Ja, Jb]

    return residuals


def refine_homographies(
    reference: int,
    initial: dict[int, np.ndarray],
    edges: list[PairGeometry],
    features: dict[int, Features],
    shapes: dict[int, tuple[int, int]],
    options: LMOptions = HOMOGRAPHY_LM,
) -> tuple[dict[int, np.ndarray], float]:
    """Refine all homographies to the reference jointly (Levenberg–Marquardt).

    Minimises the symmetric transfer error over verified pairs (i, j) and their inliers (a, b),
    ``Σ w² (‖x_b − π(H_j⁻¹ H_i x_a)‖² + ‖x_a − π(H_i⁻¹ H_j x_b)‖²)``, measured in the images' own
    pixels, with ``H_reference = I`` fixed; every other ``H_k`` has 8 free entries, in
    conditioned coordinates.  Residuals in the images (not distances on the reference plane)
    matter on long chains: a distance on the plane shrinks when the far images shrink, and on a
    30-view strip that pull made the mosaic 9 % too short (84 px median error against 12 px for
    the chained maps it started from).  The weights ``w`` follow :func:`robust_solve`.

    Parameters
    ----------
    initial : dict int → (3, 3) ndarray
        Start maps (image pixels → reference pixels) of every image to refine.
    edges : list of PairGeometry
        Verified pairs among them.

    Returns
    -------
    maps : dict int → (3, 3) ndarray
        Refined maps, ``H[2, 2] == 1``.
    rms : float
        Final RMS residual, in the images' own pixels.
    """
    members = sorted(initial)
    Tr = _conditioner(shapes[reference])
    T = {m: _conditioner(shapes[m]) for m in members}
    # G_m = Tr H_m T_m⁻¹ maps conditioned image coords to conditioned reference coords
    G = {m: Tr @ initial[m] @ np.linalg.inv(T[m]) for m in members}
    G = {m: g / g[2, 2] for m, g in G.items()}
    rows = directed_rows(edges, features)
    if len(rows.x) == 0:
        return {m: initial[m] / initial[m][2, 2] for m in members}, float("nan")
    lut = {m: k for k, m in enumerate(members)}
    # points in conditioned coordinates of their own image
    Tsrc = np.stack([T[m] for m in members])[[lut[a] for a in rows.source]][rows.edge_of_row]
    Ttgt = np.stack([T[m] for m in members])[[lut[b] for b in rows.target]][rows.edge_of_row]
    X = np.einsum("mij,mj->mi", Tsrc, np.c_[rows.x, np.ones(len(rows.x))])
    Y = np.einsum("mij,mj->mi", Ttgt, np.c_[rows.y, np.ones(len(rows.y))])[:, :2]
    problem = BlockSparseProblem(
        [8] * len(members), [m == reference for m in members],
        np.c_[[lut[a] for a in rows.source], [lut[b] for b in rows.target]], rows.bounds,
        _transfer_residuals(rows, members, X, Y))
    scale = (1.0 / Ttgt[:, 0, 0])[:, None]  # conditioned units → pixels of the target image
    start = problem.pack([G[m].ravel()[:8] for m in members])
    full, e = robust_solve(problem, start, scale, rows.size2, options)
    out = {}
    for m, p in zip(members, problem.unpack(full)):
        H = np.linalg.inv(Tr) @ np.append(p, 1.0).reshape(3, 3) @ T[m]
        out[m] = H / H[2, 2]
    return out, float(np.sqrt(e @ e / len(e)))
