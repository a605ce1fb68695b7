"""Joint refinement over all verified inliers against exact ground truth."""

from __future__ import annotations

import numpy as np

from datasets_synth.correspondences import random_homography
from stitcher.registration.bundle import refine_homographies
from stitcher.types import Features, PairGeometry


def test_joint_refinement_closes_a_loop():
    """Three images with exact correspondences; a perturbed start is pulled back to the truth."""
    rng = np.random.default_rng(1)
    shape = (480, 640)
    H = {0: np.eye(3), 1: random_homography(rng, (640, 480), 0.05), 2: random_homography(rng, (640, 480), 0.05)}
    # a common set of reference points, seen by every image
    X = rng.uniform(0, 1, (300, 2)) * [639, 479]
    kp = {}
    for m, Hm in H.items():
        q = np.c_[X, np.ones(len(X))] @ np.linalg.inv(Hm).T
        kp[m] = q[:, :2] / q[:, 2:]
    feats = {m: Features(m, kp[m], np.zeros((len(X), 128), np.float32)) for m in H}
    idx = np.arange(len(X))
    edges = [PairGeometry(i, j, None, np.stack([idx, idx], 1), len(X), (), True) for i, j in ((0, 1), (1, 2), (0, 2))]
    start = {0: np.eye(3), 1: H[1] @ np.array([[1, 0, 3.0], [0, 1, -2.0], [0, 0, 1]]), 2: H[2] @ np.diag([1.01, 0.99, 1])}
    out, rms = refine_homographies(0, start, edges, feats, {m: shape for m in H})
    assert rms < 1e-6
    g = np.stack(np.meshgrid(np.linspace(0, 639, 8), np.linspace(0, 479, 8)), -1).reshape(-1, 2)
    for m in (1, 2):
        a = np.c_[g, np.ones(len(g))] @ out[m].T
        b = np.c_[g, np.ones(len(g))] @ H[m].T
        assert np.abs(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:]).max() < 1e-6


def test_joint_refinement_weights_correspondences_by_keypoint_size():
    """Correspondences whose location error grows with keypoint size (as SIFT's does): with the
    sizes known, the refinement down-weights the large, imprecise ones and lands closer to the
    truth than plain least squares."""
    rng = np.random.default_rng(2)
    shape = (480, 640)
    H1 = random_homography(rng, (640, 480), 0.05)
    X = rng.uniform(0, 1, (600, 2)) * [639, 479]
    q = np.c_[X, np.ones(len(X))] @ np.linalg.inv(H1).T
    kp1 = q[:, :2] / q[:, 2:]
    size = np.where(rng.random(len(X)) < 0.3, 40.0, 3.0)  # 30 % large keypoints
    noise = rng.normal(size=X.shape) * (0.05 * size)[:, None]  # 2 px error on the large ones
    idx = np.arange(len(X))
    edges = [PairGeometry(0, 1, None, np.stack([idx, idx], 1), len(X), (), True)]
    g = np.stack(np.meshgrid(np.linspace(0, 639, 8), np.linspace(0, 479, 8)), -1).reshape(-1, 2)

    def error(sizes):
        feats = {0: Features(0, X + noise, np.zeros((len(X), 1), np.float32), sizes=sizes),
                 1: Features(1, kp1, np.zeros((len(X), 1), np.float32), sizes=sizes)}
        out, _ = refine_homographies(0, {0: np.eye(3), 1: H1}, edges, feats, {0: shape, 1: shape})
        a = np.c_[g, np.ones(len(g))] @ out[1].T
        b = np.c_[g, np.ones(len(g))] @ H1.T
        return np.linalg.norm(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:], axis=1).mean()

    with_sizes, without = error(size), error(None)
    assert with_sizes < 0.7 * without, (with_sizes, without)


def test_camera_adjustment_takes_a_correspondence_behind_a_camera_as_an_outlier():
    """Three cameras 20° apart with exact correspondences, and a fourth, 170° from the first,
    that shares only a picture with it: that pair's rows are far off or behind a camera.  They are
    outliers at a capped residual, not a reason to reject the whole parameter vector (which
    once ended in a TypeError): the adjustment converges on the true rotations."""
    from datasets_synth.render import rotation
    from stitcher.geometry.cameras import Camera, intrinsics
    from stitcher.registration.bundle import adjust_cameras

    rng = np.random.default_rng(3)
    shape, f = (480, 640), 500.0
    K = intrinsics(f, shape)
    R = {0: rotation(-20, 1, 0), 1: rotation(0), 2: rotation(20, -1, 0.5), 3: rotation(150, 0, 0)}
    dirs = rng.normal(size=(3000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)

    def seen(m):
        q = dirs @ R[m].T @ K.T
        ok = q[:, 2] > 0
        with np.errstate(all="ignore"):
            p = q[:, :2] / q[:, 2:]
        return ok & (p[:, 0] >= 0) & (p[:, 0] < 640) & (p[:, 1] >= 0) & (p[:, 1] < 480), p

    vis, pix = zip(*(seen(m) for m in range(4)))
    feats = {m: Features(m, np.nan_to_num(pix[m]), np.zeros((len(dirs), 1), np.float32)) for m in range(4)}
    edges = []
    for i, j in ((0, 1), (1, 2), (0, 2)):
        both = np.flatnonzero(vis[i] & vis[j])
        edges.append(PairGeometry(i, j, None, np.stack([both, both], 1), len(both), (), True))
    # the chance pair: view 0's points "matched" to view 3's (a picture seen in two directions)
    a = np.flatnonzero(vis[0])[:80]
    b = np.flatnonzero(vis[3])[:80]
    edges.append(PairGeometry(0, 3, None, np.stack([a, b], 1), 80, (), True))
    # view 3 starts where it truly looks: the chance pair's rows, 170° apart, lie behind the
    # other camera from the start
    start = {m: Camera(K, rotation(0.5 * m, 0.3, 0) @ R[m], None) for m in range(4)}
    fit = adjust_cameras(1, start, edges, feats)
    assert fit.converged and np.isfinite(fit.rms)
    for m in (0, 2):
        rel = np.asarray(fit.cameras[m].R) @ np.asarray(fit.cameras[1].R).T
        true = R[m] @ R[1].T
        assert np.degrees(np.arccos(np.clip((np.trace(rel @ true.T) - 1) / 2, -1, 1))) < 0.05
