"""Joint refinement of a panorama's geometry over every verified inlier.

The homography model (:func:`refine_homographies`): every image's map to the reference plane,
8 free entries each, refined together so that chains do not drift and loops close.  Both models
share the pieces here: the verified inliers stacked as *directed rows* (each correspondence in
both directions, so that the error is symmetric), the keypoint-size error model, and the
robust reweighting recipe, all solved by :class:`stitcher.geometry.optimize.BlockSparseProblem`.

All coordinates are full-resolution pixels (x, y), pixel centres at integers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..geometry.cameras import Camera, distort, distortion_jacobian, left_jacobian, rotvec_to_matrix, undistort
from ..geometry.optimize import HUBER_K, BlockSparseProblem, LMOptions, huber_weights, location_sigma
from ..types import Features, PairGeometry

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
    first solve the variance model of :func:`~stitcher.geometry.optimize.location_sigma` is fitted to the
    residuals and each row weighted by ``1/σ`` and a Huber loss on ``e/σ`` (IRLS).

    Returns the full parameter vector, the final pixel residual lengths (M,) and the weights
    (M, 1) of the last solve.
    """
    w = np.reshape(scale, (-1, 1))
    full, _ = problem.solve(start, options, w)
    for _ in range(passes):
        e = problem.errors(full) * np.ravel(scale)
        if not np.all(np.isfinite(e)):  # only where the start itself is outside the model
            raise FloatingPointError("the adjustment's start cannot be evaluated")
        sigma = location_sigma(e, size2)
        z = e / sigma
        k = HUBER_K * 1.4826 * max(float(np.median(z)), 1e-9)
        w = (np.ravel(scale) * (huber_weights(z, k) / sigma))[:, None]
        full, _ = problem.solve(full, options, w)
    return full, problem.errors(full) * np.ravel(scale), w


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

    # conditioned images span about [-1, 1]²: a residual is capped at their diagonal, and a row
    # sent through the target plane's horizon is an outlier at that cap (see _camera_residuals)
    cap = 2.0 * np.sqrt(2.0)

    def residuals(params: list[np.ndarray], jacobian: bool):
        G = np.stack([np.append(p, 1.0).reshape(3, 3) for p in params])
        if not np.all(np.isfinite(G)):
            return None, None
        try:
            Ginv = np.linalg.inv(G)
        except np.linalg.LinAlgError:
            return None, None
        Mt = np.matmul(Ginv[tb], G[sa])[edge]  # (M, 3, 3): source → target, per row
        q = np.einsum("mij,mj->mi", Mt, X)
        undefined = ~(q[:, 2] > 1e-9) | ~np.all(np.isfinite(q), axis=1)
        q = np.where(undefined[:, None], np.array([0.0, 0.0, 1.0]), q)
        inv = 1.0 / q[:, 2]
        u = q[:, :2] * inv[:, None]
        r = u - Y
        length = np.hypot(r[:, 0], r[:, 1])
        capped = undefined | (length > cap)
        r *= np.where(capped, cap / np.maximum(length, 1e-300), 1.0)[:, None]
        r[undefined] = [cap, 0.0]
        if not jacobian:
            return r, None
        Bi = Ginv[tb][edge]  # (M, 3, 3)
        # D[m, c, k] = ∂u_c/∂q through column k of G_b⁻¹: (G_b⁻¹[c, k] − u_c G_b⁻¹[2, k]) / q₂
        D = (Bi[:, :2, :] - u[:, :, None] * Bi[:, 2:3, :]) * inv[:, None, None]
        n = len(X)
        Ja = (D[:, :, :, None] * X[:, None, None, :]).reshape(n, 2, 9)[:, :, :8]
        Jb = (D[:, :, :, None] * -q[:, None, None, :]).reshape(n, 2, 9)[:, :, :8]
        Ja[capped] = 0.0
        Jb[capped] = 0.0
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
        Final RMS residual, in the images' own pixels; NaN (and the initial maps) when the
        refinement could not be evaluated.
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
    try:
        with np.errstate(all="ignore"):
            full, e, _ = robust_solve(problem, start, scale, rows.size2, options)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError):
        return {m: initial[m] / initial[m][2, 2] for m in members}, float("nan")
    out = {}
    for m, p in zip(members, problem.unpack(full)):
        H = np.linalg.inv(Tr) @ np.append(p, 1.0).reshape(3, 3) @ T[m]
        out[m] = H / H[2, 2]
    return out, float(np.sqrt(e @ e / len(e)))


# --------------------------------------------------------------------------------------------
# The rotating-camera model
# --------------------------------------------------------------------------------------------
#: LM settings of the camera bundle adjustment.
CAMERA_LM = LMOptions(max_iterations=30, damping=1e-4, max_damping=1e8, rel_tol=1e-8)

#: A focal length's prior: a deviation of this fraction from the prior's value weighs as much as
#: one typical pair's correspondences each one pixel off.  Where the data tell the focal, they
#: outweigh it (a full turn closes only at the right focal: parrington's moved 15 %); where they
#: hardly do (two narrow views), it keeps the focal from wandering along a flat valley (barcode's
#: two views: 10 000 → 16 000 px in 30 steps, the cost falling by a seventh).
FOCAL_PRIOR_SPREAD = 0.1


@dataclass(frozen=True)
class CameraFit:
    """Result of :func:`adjust_cameras`.

    Attributes
    ----------
    cameras : dict int → Camera
    rms : float
        RMS residual of the verified inliers, pixels of the target images.
    converged : bool
        False when the adjustment could not lower the cost (the start is then returned).
    k1 : float or None
        The estimated radial distortion coefficient, when asked for.
    """

    cameras: dict
    rms: float
    converged: bool
    k1: float | None = None


def _camera_residuals(rows: DirectedRows, members: list[int], R0: np.ndarray, centres: np.ndarray, n_rot: int,
                      focal_block: np.ndarray, k_fixed, k_block: int | None, priors: list[tuple[int, float]]):
    """Residual function of the rotation model for :class:`BlockSparseProblem`.

    Blocks: rotation vectors ω_m (3 each; camera m's rotation is ``exp([ω_m]) R0_m``), then the
    focal lengths (1 each, several images may share one), then k1 (when estimated).  Row
    (a → b, x_a, x_b): ``n_a`` = undistorted focal-normalised point of x_a, ``q = R_b R_aᵀ (n_a, 1)``,
    prediction ``p = f_b D_b(q₀₁ / q₂) + c_b``, residual ``p − x_b`` in the target image's own
    pixels.  Prior rows (one per focal prior): ``√n (f / f₀ − 1) / FOCAL_PRIOR_SPREAD`` with n the
    median number of rows of a directed edge.
    """

    lut = {m: k for k, m in enumerate(members)}
    sa = np.array([lut[a] for a in rows.source], np.int64)[rows.edge_of_row]
    tb = np.array([lut[b] for b in rows.target], np.int64)[rows.edge_of_row]
    fa, fb = focal_block[sa] - n_rot, focal_block[tb] - n_rot  # each row's images' focal lengths
    xa, xb = rows.x - centres[sa], rows.y - centres[tb]
    M = len(xa)
    P = len(priors)
    prior_block = np.array([b for b, _ in priors], np.int64)
    prior_f0 = np.array([f for _, f in priors])
    prior_w = np.sqrt(np.median(np.diff(rows.bounds))) / FOCAL_PRIOR_SPREAD if len(rows.bounds) > 1 else 0.0

    # A row that cannot be evaluated (its point behind the target camera, or outside the
    # distortion model's reach) is an outlier, not a reason to reject the parameters: its
    # residual is capped at the target image's diagonal, with no Jacobian, and so is any
    # residual beyond that (continuously: its length is clipped).  One wrong correspondence then
    # costs a constant instead of failing the whole adjustment.
    cap = 2.0 * np.hypot(centres[tb, 0], centres[tb, 1]) + 1.0

    def residuals(params: list[np.ndarray], jacobian: bool):
        w = np.stack(params[:n_rot])
        E = rotvec_to_matrix(w)
        R = E @ R0  # (members, 3, 3)
        f = np.array([params[n_rot + k][0] for k in range(len(params) - n_rot - (k_block is not None))])
        k = (float(params[-1][0]), k_fixed[1], k_fixed[2]) if k_block is not None else k_fixed
        distorted = bool(any(k))
        if not (np.all(f > 0) and np.all(np.isfinite(f)) and np.all(np.isfinite(w)) and np.all(np.isfinite(k))):
            return None, None  # parameters outside the model: the step is rejected
        f_a, f_b = f[fa], f[fb]
        d = xa / f_a[:, None]
        n = undistort(d, k) if distorted else d
        bad_n = ~np.all(np.isfinite(n), axis=1)
        n = np.where(bad_n[:, None], 0.0, n)
        m = np.c_[n, np.ones(M)]
        A = np.matmul(R[tb], np.transpose(R[sa], (0, 2, 1)))  # (M, 3, 3): camera a → camera b
        q = np.einsum("mij,mj->mi", A, m)
        behind = bad_n | ~(q[:, 2] > 1e-9)
        q = np.where(behind[:, None], np.array([0.0, 0.0, 1.0]), q)
        u = q[:, :2] / q[:, 2:3]
        Du = distort(u, k) if distorted else u
        bad_d = ~np.all(np.isfinite(Du), axis=1)
        Du = np.where(bad_d[:, None], 0.0, Du)
        r = np.empty((M + P, 2))
        r[:M] = f_b[:, None] * Du - xb
        length = np.hypot(r[:M, 0], r[:M, 1])
        undefined = behind | bad_d
        capped = undefined | (length > cap)
        r[:M] *= np.where(capped, cap / np.maximum(length, 1e-300), 1.0)[:, None]
        r[:M][undefined] = np.c_[cap, np.zeros(M)][undefined]
        r[M:, 0] = (f[prior_block - n_rot] / prior_f0 - 1.0) * prior_w
        r[M:, 1] = 0.0
        if not jacobian:
            return r, None
        inv = 1.0 / q[:, 2]
        Pq = np.zeros((M, 2, 3))  # ∂u/∂q
        Pq[:, 0, 0] = Pq[:, 1, 1] = inv
        Pq[:, :, 2] = -u * inv[:, None]
        JD = distortion_jacobian(u, k) if distorted else np.broadcast_to(np.eye(2), (M, 2, 2))
        G = f_b[:, None, None] * np.matmul(JD, Pq)  # ∂p/∂q (M, 2, 3)
        # source point's dependence on f_a (and k): J_D(n) ∂n = −d/f_a ∂f_a (− n|n|² ∂k1)
        if distorted:
            Jn = distortion_jacobian(n, k)
            Jn_inv = np.linalg.inv(Jn)
            dn_df = -np.einsum("mij,mj->mi", Jn_inv, d) / f_a[:, None]
        else:
            dn_df = -d / f_a[:, None]
        GA = np.matmul(G, A)  # ∂p/∂m (M, 2, 3)
        S = np.zeros((M, 3, 3))  # [m]×
        S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -m[:, 2], m[:, 1], -m[:, 0]
        S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = m[:, 2], -m[:, 1], m[:, 0]
        Q = np.zeros((M, 3, 3))  # [q]×
        Q[:, 0, 1], Q[:, 0, 2], Q[:, 1, 2] = -q[:, 2], q[:, 1], -q[:, 0]
        Q[:, 1, 0], Q[:, 2, 0], Q[:, 2, 1] = q[:, 2], -q[:, 1], q[:, 0]
        Jl = left_jacobian(w)
        J_wa = np.zeros((M + P, 2, 3))
        J_wb = np.zeros((M + P, 2, 3))
        J_fa = np.zeros((M + P, 2, 1))
        J_fb = np.zeros((M + P, 2, 1))
        J_wa[:M] = np.matmul(np.matmul(GA, S), Jl[sa])
        J_wb[:M] = -np.matmul(np.matmul(G, Q), Jl[tb])
        J_fa[:M, :, 0] = np.einsum("mij,mj->mi", GA[:, :, :2], dn_df)
        J_fb[:M, :, 0] = Du
        J_fa[M:, 0, 0] = prior_w / prior_f0  # prior rows use the f_a slot
        jac = [J_wa, J_wb, J_fa, J_fb]
        if k_block is not None:
            J_k = np.zeros((M + P, 2, 1))
            r2u = np.einsum("ij,ij->i", u, u)
            dn_dk = -np.einsum("mij,mj->mi", Jn_inv, n * np.einsum("ij,ij->i", n, n)[:, None]) if distorted \
                else -n * np.einsum("ij,ij->i", n, n)[:, None]
            J_k[:M, :, 0] = f_b[:, None] * (u * r2u[:, None]) + np.einsum("mij,mj->mi", GA[:, :, :2], dn_dk)
            jac.append(J_k)
        if capped.any():
            rows = np.flatnonzero(capped)
            for J in jac:
                J[rows] = 0.0
        return r, jac

    return residuals


def adjust_cameras(
    reference: int,
    cameras: dict,
    edges: list[PairGeometry],
    features: dict[int, Features],
    *,
    shared_focal: bool = False,
    focal_priors: dict[int, float] | None = None,
    estimate_k1: bool = False,
    options: LMOptions = CAMERA_LM,
    max_rows_per_pair: int | None = None,
) -> CameraFit:
    """Bundle adjustment of the rotating-camera model over every verified inlier.

    Parameters per image: a rotation (3-vector; the reference's is fixed, which fixes the gauge)
    and the focal length — one for all images with ``shared_focal`` (one camera at one focal
    length), else one each; with ``estimate_k1`` also one radial distortion coefficient k1 for
    all (the cameras' k2, k3 stay as given).  The cost is the reprojection error of each
    correspondence, both ways, in the target image's own pixels, with the keypoint-size weights
    and the Huber loss of :func:`robust_solve`; ``focal_priors`` (image → focal, e.g. from EXIF)
    add weak priors (:data:`FOCAL_PRIOR_SPREAD`).  The normal equations are block-sparse (one
    block per image and edge), so the cost grows with the number of verified pairs.

    ``max_rows_per_pair`` keeps at most that many inliers of each pair (evenly spread over its
    list), bounding the work on large sets.

    Returns the adjusted cameras, or the start with ``converged=False`` when the adjustment could
    not lower the cost.
    """

    members = sorted(cameras)
    lut = {m: k for k, m in enumerate(members)}
    if max_rows_per_pair:
        edges = [e if e.inliers <= max_rows_per_pair else
                 _thinned(e, max_rows_per_pair) for e in edges]
    rows = directed_rows(edges, features)
    k0 = next((c.distortion for c in cameras.values() if c.distortion), None) or (0.0, 0.0, 0.0)
    n_rot = len(members)
    n_f = 1 if shared_focal else n_rot
    focal_block = np.full(n_rot, n_rot, np.int64) if shared_focal else n_rot + np.arange(n_rot)
    start_f = ([float(np.median([cameras[m].focal for m in members]))] if shared_focal
               else [cameras[m].focal for m in members])
    k_block = n_rot + n_f if estimate_k1 else None
    priors = []
    for m, f0 in (focal_priors or {}).items():
        if m in lut and (not shared_focal or not priors):
            priors.append((int(focal_block[lut[m]]), float(f0)))
    R0 = np.stack([cameras[m].R for m in members])
    centres = np.stack([cameras[m].K[:2, 2] for m in members])
    residuals = _camera_residuals(rows, members, R0, centres, n_rot, focal_block, k0, k_block, priors)
    n_blocks = n_rot + n_f + (1 if estimate_k1 else 0)
    E = len(rows.source)
    slots = np.full((E + len(priors), 5 if estimate_k1 else 4), -1, np.int64)
    slots[:E, 0] = [lut[a] for a in rows.source]
    slots[:E, 1] = [lut[b] for b in rows.target]
    slots[:E, 2] = focal_block[slots[:E, 0]]
    slots[:E, 3] = focal_block[slots[:E, 1]]
    if estimate_k1:
        slots[:E, 4] = k_block
    slots[E:, 2] = [b for b, _ in priors]
    bounds = np.concatenate([rows.bounds, rows.bounds[-1] + 1 + np.arange(len(priors))])
    sizes = [3] * n_rot + [1] * n_f + ([1] if estimate_k1 else [])
    fixed = [m == reference for m in members] + [False] * (n_blocks - n_rot)
    problem = BlockSparseProblem(sizes, fixed, slots, bounds, residuals)
    start = problem.pack([np.zeros(3)] * n_rot + [np.array([f]) for f in start_f]
                         + ([np.array([k0[0]])] if estimate_k1 else []))
    size2 = np.concatenate([rows.size2, np.zeros(len(priors))])
    M = len(rows.x)
    def cost(x, w):
        r, _ = residuals(problem.unpack(x), False)
        return np.inf if r is None else float(np.sum((r * w) ** 2))

    try:
        with np.errstate(all="ignore"):
            full, e, w = robust_solve(problem, start, np.ones((M + len(priors), 1)), size2, options)
            # converged: the robust cost the last solve minimised is below the start's (a plain
            # mean or median would judge a chained start unfairly: exact on its tree's pairs)
            converged = bool(np.all(np.isfinite(e)) and cost(full, w) <= cost(start, w))
    except (np.linalg.LinAlgError, ValueError, FloatingPointError):
        converged = False
    if not converged:
        full, e = start, problem.errors(start)
    params = problem.unpack(full)
    Rs = rotvec_to_matrix(np.stack(params[:n_rot])) @ R0
    fs = [float(params[n_rot + (0 if shared_focal else k)][0]) for k in range(n_rot)]
    k1 = float(params[-1][0]) if estimate_k1 else None
    dist = (k1, k0[1], k0[2]) if estimate_k1 else (k0 if any(k0) else None)
    out = {}
    for k, m in enumerate(members):
        K = cameras[m].K.copy()
        K[0, 0] = K[1, 1] = fs[k]
        out[m] = Camera(K, Rs[k], dist)
    em = e[:M]
    return CameraFit(out, float(np.sqrt(em @ em / max(len(em), 1))), bool(converged), k1)


def _thinned(e: PairGeometry, n: int) -> PairGeometry:
    """The pair with only ``n`` of its inliers, evenly spread over its list."""
    keep = np.linspace(0, e.inliers - 1, n).round().astype(int)
    return replace(e, pairs=np.asarray(e.pairs)[keep])
