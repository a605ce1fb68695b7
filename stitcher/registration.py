"""Pair geometry (RANSAC → ML refinement → guided matching, verified) and global alignment.

Global alignment: the verified pairs form a match graph; each connected component is one panorama;
its reference is the graph centre; homographies are chained along a maximum-weight spanning tree
and then refined jointly over every verified inlier, so long chains do not drift and loops close.
All coordinates are full-resolution pixels (x, y), pixel centres at integers.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np

from .config import StitchConfig
from .homography import apply_homography
from .matching import _as_vectors, guided, nearest_rows, pair_distances
from .ransac import find_homography, refit_homography
from .types import Alignment, Features, Matches, PairGeometry
from .warping import fit_on_plane, plane_stretch

__all__ = ["candidate_pairs", "pair_geometry", "components", "align_component", "inconsistent_pair",
           "tree_contradictions"]


# --------------------------------------------------------------------------------------------
# Candidate pairs
# --------------------------------------------------------------------------------------------
def all_pairs(indices: Sequence[int], k: int) -> list[tuple[int, int]] | None:
    """Every pair ``(a, b)``, ``a`` before ``b`` in ``indices``, when a set of that size matches
    all its pairs (at most ``2k + 1`` images, with ``k`` candidate partners per image); else
    ``None`` (the pairs are then chosen from the features: :func:`candidate_pairs`)."""
    n = len(indices)
    if n > 2 * k + 1:
        return None
    return [(indices[a], indices[b]) for a in range(n) for b in range(a + 1, n)]


def candidate_pairs(features: list[Features], k: int, seed: int = 0, per_image: int = 300) -> list[tuple[int, int]]:
    """Pairs worth matching, ``(i, j)`` with ``i < j``.

    Small sets (≤ 2k + 1 images): all pairs.  Larger sets: every image votes with up to
    ``per_image`` of its features for the image holding each feature's nearest neighbour among a
    pooled sample of all images' features; each image keeps its ``k`` most-voted partners
    (as AutoStitch does), and a pair is kept if either side chose it.
    """
    n = len(features)
    if (small := all_pairs(range(n), k)) is not None:
        return small
    rng = np.random.default_rng(seed)
    pooled, owner = [], []
    for pos, f in enumerate(features):
        take = rng.choice(len(f), min(len(f), per_image), replace=False) if len(f) else np.zeros(0, int)
        pooled.append(_as_vectors(f.descriptors[take], f.binary))
        owner.append(np.full(len(take), pos))
    V = np.concatenate(pooled)
    own = np.concatenate(owner)
    # pooled rows are grouped by image: image o owns the columns bounds[o]:bounds[o + 1]
    bounds = np.searchsorted(own, np.arange(n + 1))

    def other_images_only(start: int, stop: int, E: np.ndarray) -> None:
        for o in np.unique(own[start:stop]):  # a loop over the few images in a block
            r0, r1 = max(bounds[o], start) - start, min(bounds[o + 1], stop) - start
            E[r0:r1, bounds[o] : bounds[o + 1]] = np.inf

    nn = nearest_rows(V, V, exclude=other_images_only)[0]
    votes = np.zeros((n, n))
    np.add.at(votes, (own, own[nn]), 1.0)
    votes = votes + votes.T
    chosen = set()
    for i in range(n):
        for j in np.argsort(-votes[i], kind="stable")[:k]:
            if j != i and votes[i, j] > 0:
                chosen.add((min(i, int(j)), max(i, int(j))))
    return sorted(chosen)


# --------------------------------------------------------------------------------------------
# Pair geometry
# --------------------------------------------------------------------------------------------
def _sane(H: np.ndarray, shape_i: tuple[int, int]) -> str:
    """Empty when ``H`` is a plausible image-to-image map over image i, else why not.

    A correct map between two photos of one scene keeps orientation (no mirror image) and does not
    change local area by more than a factor 20 anywhere over the image.
    """
    h, w = shape_i
    g = np.array([[x, y] for x in (0, w / 2, w - 1) for y in (0, h / 2, h - 1)], float)
    wv = H[2, 0] * g[:, 0] + H[2, 1] * g[:, 1] + H[2, 2]
    if np.any(wv <= 0):
        return "the homography folds the image over the horizon"
    # local area scale: det of the Jacobian of the projective map = det(H) / w³
    area = np.linalg.det(H) / wv**3
    if np.any(area <= 0):
        return "the homography mirrors the image"
    if area.max() / area.min() > 20 or area.max() > 20 or area.min() < 1 / 20:
        return "the homography distorts the image implausibly (area change over 20x)"
    return ""


def _overlap_features(H: np.ndarray, fi: Features, fj: Features, shape_i, shape_j) -> int:
    """Features in the area of overlap that ``H`` (i → j) implies: the fewer of image i's
    keypoints that land inside image j and image j's that ``H⁻¹`` lands inside image i."""
    def inside(p, shape):
        h, w = shape[:2]
        return int(np.count_nonzero((p[:, 0] >= -0.5) & (p[:, 0] <= w - 0.5) & (p[:, 1] >= -0.5) & (p[:, 1] <= h - 0.5)))

    with np.errstate(all="ignore"):  # points sent to infinity fail the comparisons
        n_i = inside(apply_homography(H, fi.keypoints), shape_j) if len(fi) else 0
        n_j = inside(apply_homography(np.linalg.inv(H), fj.keypoints), shape_i) if len(fj) else 0
    return min(n_i, n_j)


def pair_geometry(
    fi: Features,
    fj: Features,
    matches: Matches,
    shape_i: tuple[int, int],
    config: StitchConfig,
    shape_j: tuple[int, int] | None = None,
) -> PairGeometry:
    """Verified homography of one pair: RANSAC on the putative matches, then guided matching
    with the current H (radius from the threshold), refit, repeated until the number of
    correspondences is stable or ``config.guided_rounds`` is reached.

    Verification (Brown & Lowe 2007): the RANSAC inliers among the putative matches satisfy
    ``inliers > 8 + 0.3 · putative matches`` and ``inliers ≥ config.min_inliers`` (checked before
    guided matching, which only runs on pairs that pass); then the final inliers must be at least
    ``config.overlap_support`` of the features in the area of overlap that H implies (Brown
    & Lowe's ``n_f``; see :func:`_overlap_features`), and :func:`_sane` must accept the map.

    The overlap test catches a consensus on repeated content: two views that share one repeated
    pattern (a poster, a tile, a copied crop) but not the scene pass the first test, since their
    putative matches are mostly on the pattern; but H then lays much more of one image over the
    other than the pattern covers, and there the features do not match.  With SIFT, every
    correct pair of the real test sets keeps at least 31 % of those features, while such chance
    pairs on a synthetic strip with repeated crops keep 6–16 % (other detectors: see
    :data:`stitcher.config.OVERLAP_SUPPORT`).

    ``shape_j`` defaults to ``shape_i``.
    """
    i, j = fi.index, fj.index
    n_put = len(matches)
    none = np.zeros((0, 2), np.int64)
    if n_put < 4:
        return PairGeometry(i, j, None, none, n_put, (), False, f"only {n_put} putative matches")
    src, dst = matches.points(fi, fj)
    # keypoints are located to ~sigma pixels of the *work* resolution, i.e. sigma / scale pixels
    # of the full-resolution coordinates the geometry is computed in
    sigma = config.sigma / min(fi.work_scale, fj.work_scale)
    fit = find_homography(src, dst, sigma=sigma, scores=matches.scores, seed=config.seed)
    if not fit.success:
        return PairGeometry(i, j, None, none, n_put, (0,), False, fit.reason)
    H = fit.H
    pairs = matches.pairs[fit.inliers]
    rounds = [len(pairs)]
    # Brown & Lowe's test weighs the inliers against the putative matches they were found
    # among, so it is made here, before guided matching: guided partners are searched near the
    # positions H predicts, so even a wrong H gathers some of them on repetitive texture, and
    # counting those would let a chance consensus pass (seen on a synthetic set: 15 of 47
    # putative matches, grown to 32 by guided rounds, on a map 1500 px off).
    need = max(config.min_inliers, int(np.floor(8 + 0.3 * n_put)) + 1)
    if len(pairs) < need:
        return PairGeometry(
            i, j, H, pairs, n_put, tuple(rounds), False,
            f"{len(pairs)} inliers < {need} needed (8 + 0.3 x {n_put} matches, at least {config.min_inliers})",
        )
    # a partner may sit up to the inlier threshold from its prediction, plus the error of H itself
    radius = 2.0 * fit.threshold
    # accept guided partners about as dissimilar as the verified matches, not more
    max_distance = 1.25 * float(np.quantile(pair_distances(fi, fj, pairs), 0.95))
    for _ in range(config.guided_rounds):
        g = guided(fi, fj, H, radius=radius, max_distance=max_distance)
        if len(g) < 4:
            break
        gs, gd = g.points(fi, fj)
        # the guided partners were searched near their predicted positions: a refit on the
        # ones H explains is the next estimate, there is no new consensus to find
        gfit = refit_homography(gs, gd, H, threshold=fit.threshold)
        if not gfit.success or gfit.num_inliers < len(pairs):
            break
        stable = abs(gfit.num_inliers - len(pairs)) <= max(1, 0.01 * len(pairs))
        H, pairs = gfit.H, g.pairs[gfit.inliers]
        rounds.append(len(pairs))
        if stable:
            break
    n_ov = _overlap_features(H, fi, fj, shape_i, shape_i if shape_j is None else shape_j)
    if len(pairs) < config.overlap_support * n_ov:
        return PairGeometry(
            i, j, H, pairs, n_put, tuple(rounds), False,
            f"its {len(pairs)} inliers are only {100 * len(pairs) / n_ov:.0f}% of the {n_ov} features in the "
            f"overlap its map implies (at least {100 * config.overlap_support:.0f}% needed): the images "
            "probably share a repeated pattern, not the scene",
        )
    why = _sane(H, shape_i)
    if why:
        return PairGeometry(i, j, H, pairs, n_put, tuple(rounds), False, why)
    return PairGeometry(i, j, H, pairs, n_put, tuple(rounds), True)


# --------------------------------------------------------------------------------------------
# Match graph
# --------------------------------------------------------------------------------------------
class _DisjointSets:
    """Union–find over image indices (path halving)."""

    def __init__(self, items) -> None:
        self.parent = {a: a for a in items}

    def find(self, a: int) -> int:
        parent = self.parent
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def union(self, a: int, b: int) -> bool:
        """Join the sets of a and b; False when they were one set already."""
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return False
        self.parent[ra] = rb
        return True


def components(n: int, pairs: list[PairGeometry]) -> list[tuple[int, ...]]:
    """Connected components of the verified-pair graph, largest first (ties: lowest index)."""
    sets = _DisjointSets(range(n))
    for p in pairs:
        if p.verified:
            sets.union(p.i, p.j)
    groups: dict[int, list[int]] = {}
    for a in range(n):
        groups.setdefault(sets.find(a), []).append(a)
    return sorted((tuple(g) for g in groups.values()), key=lambda g: (-len(g), g[0]))


def _spanning_tree(members: tuple[int, ...], edges: list[PairGeometry]) -> dict[int, list[int]]:
    """Maximum-weight spanning tree (weight = inliers), Kruskal; adjacency lists."""
    sets = _DisjointSets(members)
    adj: dict[int, list[int]] = {m: [] for m in members}
    for e in sorted(edges, key=lambda e: (-e.inliers, e.i, e.j)):
        if sets.union(e.i, e.j):
            adj[e.i].append(e.j)
            adj[e.j].append(e.i)
    return adj


def _hops(adj: dict[int, list[int]], start: int) -> dict[int, int]:
    dist = {start: 0}
    q = deque([start])
    while q:
        a = q.popleft()
        for b in adj[a]:
            if b not in dist:
                dist[b] = dist[a] + 1
                q.append(b)
    return dist


def choose_reference(
    members: tuple[int, ...],
    edges: list[PairGeometry],
    chained: dict[int, np.ndarray] | None = None,
    shapes: dict[int, tuple[int, int]] | None = None,
    max_stretch: float = float("inf"),
) -> int:
    """The reference image: the graph centre among the images whose plane holds the most views.

    Without ``chained`` maps: the graph centre, i.e. the smallest eccentricity in the
    verified-pair graph (ties → most inliers, then lowest index).

    With ``chained`` (maps of every member to any one member's plane) and ``shapes``: first the
    number of images that each candidate's plane would hold within ``max_stretch`` counts, since
    on a wide set the graph centre can lie off the geometric middle (a dense graph has many
    images of equal eccentricity) and an end image's plane cannot hold the far end of the set;
    then eccentricity, inliers, and the smallest worst stretch over the images held.
    """
    adj: dict[int, list[int]] = {m: [] for m in members}
    weight = {m: 0 for m in members}
    for e in edges:
        adj[e.i].append(e.j)
        adj[e.j].append(e.i)
        weight[e.i] += e.inliers
        weight[e.j] += e.inliers

    def on_plane_of(c: int) -> tuple[int, float]:
        if chained is None or shapes is None:
            return 0, 0.0
        to_c = np.linalg.inv(chained[c])
        st = [plane_stretch(to_c @ chained[k], shapes[k]) for k in members]
        held = [x for x in st if x <= max_stretch]
        return -len(held), max(held, default=float("inf"))

    held = {m: on_plane_of(m) for m in members}
    return min(members, key=lambda m: (held[m][0], max(_hops(adj, m).values()), -weight[m], held[m][1], m))


# --------------------------------------------------------------------------------------------
# Joint refinement
# --------------------------------------------------------------------------------------------
def _conditioner(shape: tuple[int, int]) -> np.ndarray:
    """Similarity taking an image's pixels to about [-1, 1]² (for a well-conditioned problem)."""
    h, w = shape
    s = 2.0 / max(h, w)
    return np.array([[s, 0, -s * (w - 1) / 2], [0, s, -s * (h - 1) / 2], [0, 0, 1.0]])


def _transfer_and_jac(Ga: np.ndarray, Gb_inv: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Derivatives of the transfer ``u = π(G_b⁻¹ G_a X)`` of source points into their target
    image by the 8 free entries of ``G_a`` and of ``G_b``, for one directed edge.

    ``Ga`` (3, 3) maps the source image to the reference plane, ``Gb_inv`` (3, 3) is the inverse
    of the target image's map, ``X`` (n, 3) the source points.  With ``p = G_a X`` and
    ``q = G_b⁻¹ p``: ``∂q/∂G_a[k, l] = G_b⁻¹[:, k] X_l`` and, from ``d(G⁻¹) = −G⁻¹ dG G⁻¹``,
    ``∂q/∂G_b[k, l] = −G_b⁻¹[:, k] q_l``; then ``∂u = (∂q₀₁ − u ∂q₂) / q₂``.
    Returns the two Jacobians, (n, 2, 8) each.
    """
    q = X @ (Gb_inv @ Ga).T
    inv = 1.0 / q[:, 2]
    u = q[:, :2] * inv[:, None]
    # D[n, c, k] = ∂u_c/∂q through column k of G_b⁻¹: (G_b⁻¹[c, k] − u_c G_b⁻¹[2, k]) / q₂
    D = (Gb_inv[None, :2, :] - u[:, :, None] * Gb_inv[None, 2:3, :]) * inv[:, None, None]
    n = len(X)
    Ja = (D[:, :, :, None] * X[:, None, None, :]).reshape(n, 2, 9)[:, :, :8]
    Jb = (D[:, :, :, None] * -q[:, None, None, :]).reshape(n, 2, 9)[:, :, :8]
    return Ja, Jb


#: Huber threshold in robust standard deviations of the normalised residuals (1.345: 95 %
#: efficiency on Gaussian errors), and the number of reweighting passes after least squares.
_HUBER_K = 1.345
_HUBER_PASSES = 2


def _directed_sizes2(edges: list[PairGeometry], features: dict[int, Features]) -> np.ndarray:
    """``size_a² + size_b²`` of every inlier correspondence, in the order refine_jointly stacks
    its rows: each pair's correspondences forward, then the same backward (the sum is the same
    both ways); zeros when a detector reported no sizes."""
    out = []
    for e in edges:
        sa, sb = features[e.i].sizes, features[e.j].sizes
        if sa is None or sb is None or len(sa) != len(features[e.i]) or len(sb) != len(features[e.j]):
            s2 = np.zeros(len(e.pairs))
        else:
            s2 = sa[e.pairs[:, 0]] ** 2 + sb[e.pairs[:, 1]] ** 2
        out += [s2, s2]
    return np.concatenate(out) if out else np.zeros(0)


def _location_sigma(e: np.ndarray, size2: np.ndarray) -> np.ndarray:
    """Per-correspondence error scale σ (M,) from residual lengths ``e`` (M,), pixels.

    Least-squares fit of ``e² ≈ a + b · size2`` over the residuals below 5 × their median
    (the gross ones would only inflate it), with ``a > 0`` and ``b ≥ 0``; without size
    information (or without a trend) this is one σ for all, i.e. plain least squares.
    """
    med2 = max(float(np.median(e * e)), 1e-12)
    use = e * e < 25.0 * med2
    if not use.any():
        return np.full(len(e), np.sqrt(med2))
    a, b = float(np.mean(e[use] ** 2)), 0.0
    if np.ptp(size2[use]) > 0:
        A = np.c_[np.ones(int(use.sum())), size2[use]]
        coef, *_ = np.linalg.lstsq(A, e[use] ** 2, rcond=None)
        if coef[1] > 0:
            a, b = max(float(coef[0]), 0.05 * med2), float(coef[1])
    return np.sqrt(a + b * size2)


def refine_jointly(
    reference: int,
    initial: dict[int, np.ndarray],
    edges: list[PairGeometry],
    features: dict[int, Features],
    shapes: dict[int, tuple[int, int]],
    iterations: int = 20,
) -> tuple[dict[int, np.ndarray], float]:
    """Refine all homographies to the reference jointly (Levenberg–Marquardt).

    Minimises the symmetric transfer error over verified pairs (i, j) and their inliers (a, b),
    ``Σ w² (‖x_b − π(H_j⁻¹ H_i x_a)‖² + ‖x_a − π(H_i⁻¹ H_j x_b)‖²)``, measured in the images' own
    pixels, with ``H_reference = I`` fixed; every other ``H_k`` has 8 free entries, in
    conditioned coordinates.  Residuals in the images (not distances on the reference plane)
    matter on long chains: a distance on the plane shrinks when the far images shrink, and on a
    30-view strip that pull made the mosaic 9 % too short (84 px median error against 12 px for
    the chained maps it started from).  After a first least-squares solve the weight ``w`` also
    divides by the correspondence's expected location error (a variance model in the keypoint
    sizes, fitted to the residuals) and applies a Huber loss; two such reweighted solves follow.

    Returns the refined maps and the final RMS residual, in the images' own pixels.
    """
    members = sorted(initial)
    free = [m for m in members if m != reference]
    col = {m: 8 * k for k, m in enumerate(free)}
    Tr = _conditioner(shapes[reference])
    T = {m: _conditioner(shapes[m]) for m in members}
    # G_m = Tr H_m T_m⁻¹ maps conditioned image coords to conditioned reference coords
    G = {m: Tr @ initial[m] @ np.linalg.inv(T[m]) for m in members}
    G = {m: g / g[2, 2] for m, g in G.items()}
    # Every correspondence gives a residual in each direction: rows of "directed edges" (source
    # image, target image, source points, target points), forward and backward per pair.
    directed = []
    for e in edges:
        pa = features[e.i].keypoints[e.pairs[:, 0]]
        pb = features[e.j].keypoints[e.pairs[:, 1]]
        directed += [(e.i, e.j, pa, pb), (e.j, e.i, pb, pa)]
    tgt = np.concatenate([np.full(len(d[2]), d[1]) for d in directed])
    Xs = np.concatenate([np.c_[d[2], np.ones(len(d[2]))] @ T[d[0]].T for d in directed])
    Yt = np.concatenate([np.c_[d[3], np.ones(len(d[3]))] @ T[d[1]].T for d in directed])[:, :2]
    M = len(tgt)
    P = 8 * len(free)
    lut = np.full(max(members) + 1, -1, np.int64)
    lut[members] = np.arange(len(members))
    t_idx = lut[tgt]  # member position of each row's target image
    # conditioned units → pixels of the target image
    wgt = (1.0 / np.array([T[m][0, 0] for m in members]))[t_idx][:, None]
    # rows are stacked directed edge by directed edge: edge k owns rows bounds[k]:bounds[k + 1]
    bounds = np.cumsum([0] + [len(d[2]) for d in directed])
    edge_cols = [(col.get(d[0], -1), col.get(d[1], -1)) for d in directed]  # -1: the fixed reference
    edge_members = [(lut[d[0]], lut[d[1]]) for d in directed]  # positions in the stacked maps

    def maps(Gd: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """The maps (members, 3, 3) and their inverses (NaN when a trial step made one singular:
        the cost is then NaN and the step is rejected)."""
        Garr = np.stack([Gd[m] for m in members])
        try:
            return Garr, np.linalg.inv(Garr)
        except np.linalg.LinAlgError:
            return Garr, np.full_like(Garr, np.nan)

    def residual(Gd: dict[int, np.ndarray], w: np.ndarray) -> np.ndarray:
        """Weighted residuals (M, 2), in pixels of each row's target image."""
        Garr, Ginv = maps(Gd)
        r = np.empty((M, 2))
        for k, (sa, tb) in enumerate(edge_members):  # one step per directed edge, not per point
            sl = slice(bounds[k], bounds[k + 1])
            q = Xs[sl] @ (Ginv[tb] @ Garr[sa]).T
            r[sl] = q[:, :2] / q[:, 2:3]
        r -= Yt
        r *= w
        return r

    def normal_equations(Gd: dict[int, np.ndarray], r: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """JᵀJ (P, P) and Jᵀr (P,) at the maps ``Gd`` with their residuals ``r``, assembled from
        8 × 8 blocks, one loop step per directed edge: neither the full Jacobian (2M × P,
        mostly zeros) nor a per-point stack of them is ever formed."""
        Garr, Ginv = maps(Gd)
        JtJ = np.zeros((P, P))
        g = np.zeros(P)
        for k, (ca, cb) in enumerate(edge_cols):
            sl = slice(bounds[k], bounds[k + 1])
            sa, tb = edge_members[k]
            Ja, Jb = _transfer_and_jac(Garr[sa], Ginv[tb], Xs[sl])
            A = (Ja * w[sl, :, None]).reshape(-1, 8)
            B = (Jb * w[sl, :, None]).reshape(-1, 8)
            rr = r[sl].ravel()
            if ca >= 0:
                JtJ[ca : ca + 8, ca : ca + 8] += A.T @ A
                g[ca : ca + 8] += A.T @ rr
            if cb >= 0:
                JtJ[cb : cb + 8, cb : cb + 8] += B.T @ B
                g[cb : cb + 8] += B.T @ rr
            if ca >= 0 and cb >= 0:
                AB = A.T @ B
                JtJ[ca : ca + 8, cb : cb + 8] += AB
                JtJ[cb : cb + 8, ca : ca + 8] += AB.T
        return JtJ, g

    def unpack(x: np.ndarray) -> dict[int, np.ndarray]:
        out = {reference: G[reference]}
        for m in free:
            out[m] = np.append(x[col[m] : col[m] + 8], 1.0).reshape(3, 3)
        return out

    def levenberg_marquardt(x: np.ndarray, w: np.ndarray) -> np.ndarray:
        if P == 0:
            return x
        r = residual(unpack(x), w)
        cost = float(np.vdot(r, r))
        JtJ, g = normal_equations(unpack(x), r, w)
        lam = 1e-4
        for _ in range(iterations):
            try:
                step = np.linalg.solve(JtJ + lam * np.diag(np.maximum(np.diag(JtJ), 1e-12)), -g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            with np.errstate(all="ignore"):
                r_new = residual(unpack(x + step), w)  # a rejected step costs no Jacobian
            c_new = float(np.vdot(r_new, r_new))
            if np.isfinite(c_new) and c_new < cost:
                # 1e-8 of the cost: the maps then move by far less than 0.01 px
                done = (cost - c_new) < 1e-8 * cost
                x, r, cost = x + step, r_new, c_new
                lam = max(lam / 10, 1e-12)
                if done:
                    break
                JtJ, g = normal_equations(unpack(x), r, w)
            else:
                lam *= 10
                if lam > 1e8:
                    break
        return x

    def pixel_errors(x: np.ndarray) -> np.ndarray:
        """Per-correspondence residual length (M,), in pixels of the images themselves."""
        r = residual(unpack(x), wgt)
        return np.hypot(r[:, 0], r[:, 1])

    x = np.concatenate([G[m].ravel()[:8] for m in free]) if free else np.zeros(0)
    x = levenberg_marquardt(x, wgt)
    # Maximum likelihood needs each correspondence weighted by its own location error, and that
    # error grows with the keypoint's scale (a synthetic set: RMS 0.2 px below 8 px keypoint
    # size, 0.55 px at 15–40 px, 1.2 px beyond), with a heavy tail besides.  So: fit the
    # variance model E[e²] = a + b · (size_a² + size_b²) to the least-squares residuals, then
    # reweight by it with a Huber loss on the normalised residuals (IRLS), twice.
    size2 = _directed_sizes2(edges, features)
    for _ in range(_HUBER_PASSES):
        e = pixel_errors(x)
        sigma = _location_sigma(e, size2)
        z = e / sigma
        k = _HUBER_K * 1.4826 * max(float(np.median(z)), 1e-9)
        huber = np.sqrt(np.minimum(1.0, k / np.maximum(z, 1e-12)))
        x = levenberg_marquardt(x, wgt * (huber / sigma)[:, None])
    e = pixel_errors(x)
    cost = float(e @ e)
    Gf = unpack(x)
    out = {}
    for m in members:
        H = np.linalg.inv(Tr) @ Gf[m] @ T[m]
        out[m] = H / H[2, 2]
    rms = float(np.sqrt(cost / max(M, 1)))
    return out, rms


#: A verified pair contradicts its panorama when, under the jointly refined maps, its inliers lie
#: more than this far (median, pixels of image j) from their partners and more than
#: _INCONSISTENT_RATIO times the typical pair's median.  Correct pairs on the real sets stay
#: below 4.1 px (lens distortion, boat); a chance consensus on repeated texture was 980 px off.
_INCONSISTENT_PX = 10.0
_INCONSISTENT_RATIO = 5.0


def inconsistent_pair(
    alignment: Alignment,
    pairs: list[PairGeometry],
    features: dict[int, Features],
    shapes: dict[int, tuple[int, int]],
    max_stretch: float = float("inf"),
) -> tuple[PairGeometry, str] | None:
    """The verified pair that most clearly contradicts the panorama's maps, with the reason; None
    when every pair agrees.

    Pair verification looks at one pair alone, and repeated texture can give two images that do
    not overlap a consensus that passes it.  Loops in the match graph expose such a pair: the maps
    fitted to all pairs put its inliers far from their partners.  Only pairs among the images the
    joint refinement held are judged (the others keep chained maps), and a pair whose removal
    would split the panorama is never named (a bridge always agrees with the maps anyway).
    """
    a = alignment
    near, _ = fit_on_plane(a.homographies, shapes, max_stretch)
    edges = _verified_among(pairs, near)
    if len(edges) < 3:  # no loop, nothing can contradict
        return None
    med = np.array([_median_transfer_error(e, a.homographies, features) for e in edges])
    typical = float(np.median(med))
    limit = max(_INCONSISTENT_PX, _INCONSISTENT_RATIO * typical)
    members = tuple(sorted(near))
    for k in np.argsort(-med, kind="stable"):
        if not med[k] > limit:
            return None
        rest = [e for n, e in enumerate(edges) if n != k]
        if not any(set(members) <= set(g) for g in components(max(members) + 1, rest)):
            continue  # a bridge: without it the panorama would fall apart
        e = edges[k]
        return e, (
            f"inconsistent with the panorama: under the maps fitted to all pairs its {e.inliers} inliers lie "
            f"{med[k]:.0f} px (median) from their partners, against {typical:.1f} px for a typical pair "
            "(a chance match, e.g. on repeated texture)"
        )
    return None


def _verified_among(pairs: list[PairGeometry], images) -> list[PairGeometry]:
    """The verified pairs whose two images are both in ``images``."""
    keep = set(images)
    return [p for p in pairs if p.verified and p.i in keep and p.j in keep]


def _chain(members: tuple[int, ...], edges: list[PairGeometry]) -> tuple[int, dict[int, np.ndarray], dict]:
    """Maps of every member to one root's plane, chained along the maximum-weight spanning tree.

    Returns ``(root, maps, tree)``; the root is the graph centre (see :func:`choose_reference`).
    """
    tree = _spanning_tree(members, edges)
    by_pair = {(e.i, e.j): e.H for e in edges}
    root = choose_reference(members, edges)
    Hs = {root: np.eye(3)}
    q = deque([root])
    while q:
        a = q.popleft()
        for b in tree[a]:
            if b in Hs:
                continue
            # H_{root←b} = H_{root←a} · H_{a←b}
            H_ab = np.linalg.inv(by_pair[(a, b)]) if (a, b) in by_pair else by_pair[(b, a)]
            Hb = Hs[a] @ H_ab
            Hs[b] = Hb / Hb[2, 2]
            q.append(b)
    return root, Hs, tree


def _chain_on_reference(members, edges, shapes, max_stretch):
    """The chained maps on the chosen reference's plane: ``(reference, maps, tree, near)``, where
    ``near`` holds the images that plane can hold (see :func:`fit_on_plane`)."""
    root, Hs, tree = _chain(members, edges)
    # the same tree chained from another root is this chain re-expressed on that root's plane
    ref = choose_reference(members, edges, Hs, shapes, max_stretch)
    if ref != root:
        to_ref = np.linalg.inv(Hs[ref])
        Hs = {k: (to_ref @ H) / (to_ref @ H)[2, 2] for k, H in Hs.items()}
        Hs[ref] = np.eye(3)
    near, _ = fit_on_plane(Hs, shapes, max_stretch)
    return ref, Hs, tree, near


#: A verified pair outside the spanning tree contradicts the chain when, under the chained maps,
#: its inliers lie this far from their partners (median, as a fraction of image j's diagonal).
#: A correct loop-closing pair sees only the chain's drift (at most 0.052, halfdome, on the real
#: sets); a chance pair between views that do not overlap is off by about a view (4.2 on a
#: synthetic strip).
_TREE_CONTRADICTION = 0.25


def _tree_path(tree: dict[int, list[int]], a: int, b: int) -> list[tuple[int, int]]:
    """The image pairs along the spanning tree's path from ``a`` to ``b``."""
    parent = {a: a}
    q = deque([a])
    while q and b not in parent:
        x = q.popleft()
        for y in tree[x]:
            if y not in parent:
                parent[y] = x
                q.append(y)
    path = []
    while b != a:
        path.append((min(b, parent[b]), max(b, parent[b])))
        b = parent[b]
    return path


def _median_transfer_error(e: PairGeometry, maps: dict[int, np.ndarray], features: dict[int, Features]) -> float:
    """Median distance (pixels of image j) of a pair's inliers from their partners under the
    maps ``maps`` (each image → one common plane); ``inf`` for points sent to infinity."""
    pa = features[e.i].keypoints[e.pairs[:, 0]]
    pb = features[e.j].keypoints[e.pairs[:, 1]]
    with np.errstate(all="ignore"):
        r = np.linalg.norm(apply_homography(np.linalg.inv(maps[e.j]) @ maps[e.i], pa) - pb, axis=1)
    return float(np.median(np.where(np.isfinite(r), r, np.inf)))


def _overlap_support(e: PairGeometry, features: dict[int, Features], shapes) -> float:
    """A pair's inliers over the features in the overlap its map implies (see pair_geometry)."""
    n_ov = _overlap_features(e.H, features[e.i], features[e.j], shapes[e.i], shapes[e.j])
    return e.inliers / max(n_ov, 1)


def tree_contradictions(
    members: tuple[int, ...],
    pairs: list[PairGeometry],
    features: dict[int, Features],
    shapes: dict[int, tuple[int, int]],
    max_stretch: float = float("inf"),
) -> list[tuple[PairGeometry, str]]:
    """Verified pairs that break a loop of the match graph, found before the joint refinement.

    The joint refinement cannot expose a wrong pair that closes a loop: with 8 free entries per
    map it bends the images around the loop until the pair fits (on a synthetic strip, a chance
    pair between the 2nd and the 10th view ended 2 px from its partners while correct pairs were
    pushed 50 px off, and three views beyond the reference plane's horizon).  So each verified
    pair outside the maximum-weight spanning tree is checked against the tree's chained maps; when
    they contradict it (see ``_TREE_CONTRADICTION``), the loop it closes with the tree's path
    holds a wrong pair, and the one with the weakest overlap support (see :func:`pair_geometry`)
    is taken out: usually the pair itself, but it can be a tree pair that a chance match
    outweighed.  Then the tree is built again and the check repeated.  Returns ``(pair, reason)``
    in the order they were taken out.
    """
    edges = _verified_among(pairs, members)
    out: list[tuple[PairGeometry, str]] = []
    support: dict[tuple[int, int], float] = {}
    while len(members) >= 3:
        # Only pairs among the images a flat panorama holds on the reference's plane are judged:
        # far around a wide set the chain passes near the plane's horizon and drifts without bound
        # (a correct 360° loop-closing pair of parrington lies 2 image diagonals off its chain).
        _, Hs, tree, near = _chain_on_reference(members, edges, shapes, max_stretch)
        worst = None
        for e in edges:
            if e.j in tree[e.i] or e.i not in near or e.j not in near:
                continue
            med = _median_transfer_error(e, Hs, features)
            if med > _TREE_CONTRADICTION * float(np.hypot(*shapes[e.j][:2])) and (worst is None or med > worst[0]):
                worst = (med, e)
        if worst is None:
            break
        med, e = worst
        by_pair = {(x.i, x.j): x for x in edges}
        loop = [e] + [by_pair[ij] for ij in _tree_path(tree, e.i, e.j)]
        for x in loop:
            if (x.i, x.j) not in support:
                support[(x.i, x.j)] = _overlap_support(x, features, shapes)
        bad = min(loop, key=lambda x: (support[(x.i, x.j)], x.inliers, x.i, x.j))
        out.append((bad, (
            f"breaks a loop of {len(loop)} pairs (chained around the loop, the maps put the closing pair's "
            f"inliers {med:.0f} px from their partners), and it has the loop's weakest overlap support "
            f"({100 * support[(bad.i, bad.j)]:.0f}% for {bad.inliers} inliers): a chance match, e.g. on a "
            "repeated pattern")))
        edges = [x for x in edges if x is not bad]
    return out


def align_component(
    members: tuple[int, ...],
    pairs: list[PairGeometry],
    features: dict[int, Features],
    shapes: dict[int, tuple[int, int]],
    max_stretch: float = float("inf"),
) -> Alignment:
    """Reference, spanning-tree chaining and joint refinement for one connected component.

    Only images that a flat panorama can hold (stretch ≤ ``max_stretch`` on the reference plane,
    judged from the chained maps) take part in the joint refinement: a plane cannot close a loop
    around the camera, and forcing it to would bend the images it can hold.  The others keep
    their chained maps.
    """
    edges = _verified_among(pairs, members)
    if len(members) == 1:
        return Alignment(members[0], members, {members[0]: np.eye(3)}, "plane", 0.0)
    ref, Hs, _, near = _chain_on_reference(members, edges, shapes, max_stretch)
    near_edges = _verified_among(edges, near)
    out = dict(Hs)
    rms = float("nan")
    if len(near) > 1 and near_edges:
        refined, rms = refine_jointly(ref, near, near_edges, features, shapes)
        out.update(refined)
    return Alignment(ref, tuple(sorted(members)), out, "plane", rms)
