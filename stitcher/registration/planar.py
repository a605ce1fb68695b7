"""Planar models for flat work: translation, similarity, affine — each solved once over every
verified pair.

A stage moving a microscope slide, a flatbed scanner under a poster moved by hand, a document
shot from straight above: the true motion between tiles has two to six parameters, not a
homography's eight, and chaining pair maps along a spanning tree lets every link's error add up
across the grid (a poster of 4 × 5 scans chained by homographies came out 15 % small in one
corner).  Here each image k has a map ``M_k(x) = A_k x + t_k`` onto the reference image's pixels
(``A_k`` the identity for translation, ``[[a, −b], [b, a]]`` for similarity, free for affine) and
the maps are found together: the inliers ``(x, y)`` of every verified pair (i, j) must land on
the same point, ``M_i(x) = M_j(y)``, which is linear in the parameters, so one
least-squares solve with the reference fixed places every tile at once; a few reweighted solves
(Huber's loss, its scale from the residuals' median) keep a stray correspondence from pulling.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from ..geometry.optimize import huber_weights
from ..geometry.projections import PlaneProjection
from ..geometry.transforms import Homography
from ..types import Features, PairGeometry
from .graph import chain_on_reference, verified_among
from .models import HomographyModel

__all__ = ["PLANAR_MODELS", "PARAMETERS", "PlanarModel", "solve_planar", "parameters_of", "planar_fits",
           "planar_choice", "PLANAR_FACTOR", "PLANAR_MARGIN_PX"]

#: The planar models by name, fewest parameters first.
PLANAR_MODELS = ("translation", "similarity", "affine")
#: Parameters per image of each model.
PARAMETERS = {"translation": 2, "similarity": 4, "affine": 6}
#: Correspondences each pair contributes at most (evenly spread over its inliers).
MAX_PER_PAIR = 200
#: Reweighted solves after the first.
PASSES = 4
#: Huber's threshold, in units of the residuals' robust σ (1.4826 × median).
HUBER_K = 2.0
#: With ``model="auto"``, a planar model is chosen when, solved over all the verified pairs at
#: once, it explains their inliers to at most this factor times (plus the margin below) the
#: pairs' own homographies' error: median over pairs of each pair's median transfer error, in
#: pixels of the feature resolution.  Chosen on the labelled corpus of ``python -m benchmarks
#: models`` (grids, scans, documents from above and at a slant, rotating renders, the real sets),
#: whose error rates it prints for this rule and its neighbours.
PLANAR_FACTOR = 1.25
PLANAR_MARGIN_PX = 0.1
#: No rule the corpus weighed is looser than this: a group whose pairs, each fitted by its own
#: affine map, already miss it skips the global solves (what a panorama of photos pays).
_LOOSEST = (2.0, 1.0)


def _design(kind: str, x: np.ndarray) -> np.ndarray:
    """(M, 2, P): the rows of ``M(x)`` in the model's parameters, for points ``x`` (M, 2).

    translation: (tx, ty), ``M(x) = x + t`` (the ``x`` is added apart); similarity: (a, b, tx, ty) with ``A = [[a, −b], [b, a]]``; affine:
    (a11, a12, a21, a22, tx, ty)."""
    m = len(x)
    px, py = x[:, 0], x[:, 1]
    one, zero = np.ones(m), np.zeros(m)
    if kind == "translation":
        return np.stack([np.stack([one, zero], 1), np.stack([zero, one], 1)], 1)
    if kind == "similarity":
        return np.stack([np.stack([px, -py, one, zero], 1), np.stack([py, px, zero, one], 1)], 1)
    return np.stack([np.stack([px, py, zero, zero, one, zero], 1), np.stack([zero, zero, px, py, zero, one], 1)], 1)


def _identity(kind: str) -> np.ndarray:
    return {"translation": np.zeros(2), "similarity": np.array([1.0, 0.0, 0.0, 0.0]),
            "affine": np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])}[kind]


def matrix_of(kind: str, theta: np.ndarray) -> np.ndarray:
    """The (3, 3) map of parameters ``theta`` under ``kind``."""
    if kind == "translation":
        return np.array([[1.0, 0.0, theta[0]], [0.0, 1.0, theta[1]], [0.0, 0.0, 1.0]])
    if kind == "similarity":
        a, b, tx, ty = theta
        return np.array([[a, -b, tx], [b, a, ty], [0.0, 0.0, 1.0]])
    a11, a12, a21, a22, tx, ty = theta
    return np.array([[a11, a12, tx], [a21, a22, ty], [0.0, 0.0, 1.0]])


def parameters_of(kind: str, H: np.ndarray) -> dict:
    """A map's parameters in ``kind``'s own terms (what the report gives): translation (x, y);
    similarity also its scale and rotation (degrees); affine its 2 × 2 matrix."""
    H = np.asarray(H, np.float64) / H[2, 2]
    out = {"x": float(H[0, 2]), "y": float(H[1, 2])}
    if kind == "similarity":
        out |= {"scale": float(np.hypot(H[0, 0], H[1, 0])), "rotation_deg": float(np.degrees(np.arctan2(H[1, 0], H[0, 0])))}
    elif kind == "affine":
        out["matrix"] = H[:2, :2].tolist()
    return out


def _points(e: PairGeometry, features: Mapping[int, Features], index: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
    """The inlier points of pair ``e`` in image i and in image j ((M, 2) float64 each; those of
    the inliers ``index`` selects, when given)."""
    pairs = e.pairs if index is None else e.pairs[index]
    return (features[e.i].keypoints[pairs[:, 0]].astype(np.float64),
            features[e.j].keypoints[pairs[:, 1]].astype(np.float64))


def _sample(n: int, most: int) -> np.ndarray:
    return np.arange(n) if n <= most else np.linspace(0, n - 1, most).round().astype(int)


def solve_planar(kind: str, reference: int, members: Sequence[int], edges: Sequence[PairGeometry],
                 features: Mapping[int, Features], max_per_pair: int = MAX_PER_PAIR
                 ) -> tuple[dict[int, np.ndarray], float]:
    """Every member's map onto the reference image's pixels under ``kind``, from all ``edges``
    (verified pairs among ``members``) at once.

    Returns ``(maps, rms)``: (3, 3) arrays by image (the reference's the identity) and the RMS
    residual in reference pixels, NaN with no usable correspondence.  A member no edge reaches
    keeps the identity (the caller's graph is connected)."""
    if kind not in PARAMETERS:
        raise ValueError(f"unknown planar model {kind!r}; use one of {', '.join(PLANAR_MODELS)}")
    members = sorted(members)
    free = [k for k in members if k != reference]
    col = {k: n for n, k in enumerate(free)}
    P = PARAMETERS[kind]
    blocks = []  # (image i, image j, x in i, y in j)
    for e in edges:
        if e.i not in col and e.i != reference or e.j not in col and e.j != reference or not len(e.pairs):
            continue
        blocks.append((e.i, e.j, *_points(e, features, _sample(len(e.pairs), max_per_pair))))
    maps = {k: np.eye(3) for k in members}
    if not blocks or not free:
        return maps, float("nan")
    rows, cols, vals, rhs = [], [], [], []
    r0 = 0
    for i, j, x, y in blocks:
        m = len(x)
        b = np.zeros((m, 2))
        for k, pts, sign in ((i, x, 1.0), (j, y, -1.0)):
            D = _design(kind, pts)  # (m, 2, P)
            if kind == "translation":  # M(x) = x + t: the point itself is no parameter's
                b -= sign * pts
            if k == reference:
                b -= sign * (D @ _identity(kind))
                continue
            rr = r0 + np.arange(2 * m).reshape(m, 2)
            rows.append(np.repeat(rr[..., None], P, axis=2).ravel())
            cols.append(np.broadcast_to(col[k] * P + np.arange(P), (m, 2, P)).ravel())
            vals.append(sign * D.ravel())
        rhs.append(b.ravel())
        r0 += 2 * m
    A, solve = _system(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), (r0, P * len(free)))
    rhs = np.concatenate(rhs)
    w = np.ones(r0)
    theta = None
    for _ in range(PASSES + 1):
        theta = solve(w, rhs)
        res = (A @ theta - rhs).reshape(-1, 2)
        e = np.hypot(res[:, 0], res[:, 1])
        sigma = max(1.4826 * float(np.median(e)), 1e-3)
        w = np.repeat(huber_weights(e / sigma, HUBER_K), 2)
    res = (A @ theta - rhs).reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum(res * res, axis=1))))
    for k in free:
        maps[k] = matrix_of(kind, theta[col[k] * P:(col[k] + 1) * P])
    return maps, rms


#: Systems up to this many matrix entries are solved dense: a small set (photos the auto model
#: weighs, a few tiles) pays no SciPy import (0.15-0.4 s of its start); larger ones sparse.
DENSE_ENTRIES = 4_000_000


def _system(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, shape: tuple[int, int]):
    """The design matrix A (M, P) of ``shape`` from its entries (dense when small, else SciPy's
    sparse), and ``solve(w, b)`` → θ (P,) of the weighted least squares min ‖diag(w)(Aθ − b)‖."""
    if shape[0] * shape[1] <= DENSE_ENTRIES:
        A = np.zeros(shape)
        np.add.at(A, (rows, cols), vals)

        def solve(w: np.ndarray, b: np.ndarray) -> np.ndarray:
            Aw = A * w[:, None]
            return np.linalg.solve(Aw.T @ Aw + np.eye(shape[1]) * 1e-9, Aw.T @ (w * b))

        return A, solve
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    A = sp.csr_matrix((vals, (rows, cols)), shape=shape)

    def solve_sparse(w: np.ndarray, b: np.ndarray) -> np.ndarray:
        Aw = sp.diags(w) @ A
        N = (Aw.T @ Aw).tocsc() + sp.identity(shape[1], format="csc") * 1e-9
        return spsolve(N, Aw.T @ (w * b))

    return A, solve_sparse


def _median_transfer(H: np.ndarray, x: np.ndarray, y: np.ndarray) -> float:
    """Median distance of ``y`` (M, 2) from ``H`` (3, 3) applied to ``x`` (M, 2)."""
    from ..geometry.homography import apply_homography

    return float(np.median(np.hypot(*(apply_homography(H, x) - y).T)))


def planar_fits(reference: int, members: Sequence[int], edges: Sequence[PairGeometry],
                features: Mapping[int, Features]) -> dict[str, float]:
    """How well each map explains a group's verified pairs (``edges``): the median over pairs of
    each pair's median inlier transfer error, in pixels of the feature resolution.

    ``"homography"``: each pair's own homography (what the matches allow); each planar model:
    its maps solved over all the pairs at once (:func:`solve_planar`), so a model that holds
    pair by pair but not around the grid (a turn of the camera passed off as a slide) is seen.
    The planar models are left out (absent) where the pairs' own affine maps already miss the
    loosest rule weighed (``_LOOSEST``).
    """
    edges = [e for e in edges if len(e.pairs) >= 3]
    if not edges:
        return {}
    pts = {(e.i, e.j): _points(e, features) for e in edges}
    scale = {(e.i, e.j): min(features[e.i].work_scale, features[e.j].work_scale) for e in edges}

    def over_pairs(map_of) -> float:
        """The median over pairs of ``map_of(e, x, y)``'s median transfer error (feature pixels)."""
        return float(np.median([_median_transfer(map_of(e, *pts[(e.i, e.j)]), *pts[(e.i, e.j)]) * scale[(e.i, e.j)]
                                for e in edges]))

    out = {"homography": over_pairs(lambda e, x, y: np.asarray(e.H))}
    if over_pairs(lambda e, x, y: pair_map("affine", x, y)) > _LOOSEST[0] * out["homography"] + _LOOSEST[1]:
        return out
    for kind in PLANAR_MODELS:
        maps, _ = solve_planar(kind, reference, members, edges, features)
        out[kind] = over_pairs(lambda e, x, y: np.linalg.inv(maps[e.j]) @ maps[e.i])
    return out


def planar_choice(fits: Mapping[str, float], factor: float = PLANAR_FACTOR, margin: float = PLANAR_MARGIN_PX
                  ) -> tuple[str | None, str]:
    """The planar model (fewest parameters first) whose fit is within ``factor`` × the pair
    homographies' + ``margin`` (see :func:`planar_fits`), or None; with the reason."""
    hom = fits.get("homography")
    if hom is None:
        return None, "no verified pairs to judge a planar model by"
    bound = factor * hom + margin
    for kind in PLANAR_MODELS:
        if kind in fits and fits[kind] <= bound:
            return kind, (f"{kind} maps solved over all the verified pairs explain their matches to {fits[kind]:.2f} px "
                          f"(median, in pixels of the feature resolution), the pairs' own homographies to {hom:.2f} px")
    tried = [k for k in PLANAR_MODELS if k in fits]
    return None, (f"no planar model explains the verified matches within {bound:.2f} px"
                  + (f" (affine: {fits['affine']:.2f} px)" if "affine" in fits else "")) if tried else \
        "the pairs' own affine maps already miss them: not a flat mosaic"


def pair_map(kind: str, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(3, 3): the least-squares map under ``kind`` taking points ``x`` (M, 2) of image i to
    their partners ``y`` (M, 2) in image j."""
    D = _design(kind, x).reshape(-1, PARAMETERS[kind])
    rhs = (y - x if kind == "translation" else y).reshape(-1)
    theta, *_ = np.linalg.lstsq(D, rhs, rcond=None)
    return matrix_of(kind, theta)


class PlanarModel(HomographyModel):
    """Translation, similarity or affine maps onto the reference image's plane (see the module's
    text): chained and checked as the homography model is — each pair by its own map under this
    model, fitted to its inliers (``features``, which the pairs index) — then solved over every
    verified pair of the component at once, not only along the tree."""

    def __init__(self, kind: str, projection: PlaneProjection, features: Mapping[int, Features] | None = None) -> None:
        if kind not in PLANAR_MODELS:
            raise ValueError(f"unknown planar model {kind!r}; use one of {', '.join(PLANAR_MODELS)}")
        super().__init__(projection)
        self.name = kind
        self.features = features  # the features the pairs index (None: chained by their homographies)

    def chain(self, members, edges, shapes):
        # each pair's map under this model, not its homography: a homography fitted on a strip
        # 100 px thick has loose perspective terms, which compound along a long chain (on a 30 x
        # 30 grid the chained maps put true neighbours 7000 px apart, and the loop check took out
        # 512 true pairs); and a flat mosaic holds every tile, so the reference is the graph
        # centre, with no plane's stretch weighed for every candidate (900 tiles: 810 000 stretches)
        f = self.features
        if f is not None:
            edges = [replace(e, H=pair_map(self.name, *_points(e, f))) if len(e.pairs) >= 3 else e for e in edges]
        return chain_on_reference(members, edges, shapes, None)

    def held(self, transforms, shapes) -> dict:
        return dict(transforms)  # a flat mosaic holds every tile

    def refine(self, reference, transforms, near, edges, features, shapes):
        members = sorted(transforms)
        among = verified_among(edges, members)
        maps, rms = solve_planar(self.name, reference, members, among, features)
        if not np.isfinite(rms):
            return dict(transforms), rms, "the global solve had no correspondences; the chained maps are kept"
        return ({k: Homography(H) for k, H in maps.items()}, rms,
                f"{self.name} maps solved over all {len(among)} verified pairs at once")
