"""Residuals of homographies: one-way transfer, symmetric transfer and Sampson errors.

Every function returns **squared** distances in the units of the input points (pixels² for pixel
input), shape ``(N,)`` for one ``H`` or ``(B, N)`` for a stack ``(B, 3, 3)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["homogeneous_t", "transfer_error_t", "transfer_error", "symmetric_transfer_error", "sampson_error"]


# --------------------------------------------------------------------------------------------
# Residuals
# --------------------------------------------------------------------------------------------
def homogeneous_t(points: np.ndarray) -> np.ndarray:
    """(N, 2) points → (3, N) homogeneous coordinates, transposed for :func:`transfer_error_t`."""
    out = np.empty((3, len(points)))
    out[:2] = points.T
    out[2] = 1.0
    return out


def transfer_error_t(H: np.ndarray, src_h: np.ndarray, dst_t: np.ndarray) -> np.ndarray:
    """Hot-path one-way transfer error on pre-transposed points.

    ``H`` (B, 3, 3), ``src_h`` (3, N) from :func:`homogeneous_t`, ``dst_t`` (2, N); returns the
    squared errors (B, N).  All B·3 projections are one (3B × 3) @ (3 × N) matrix product, and
    the rest is done in place.  Points mapped to infinity give ``inf`` or ``nan``; both fail
    every ``err < threshold`` test, which is all the RANSAC loop asks of them.
    """
    B = H.shape[0]
    P = (H.reshape(3 * B, 3) @ src_h).reshape(B, 3, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_w = np.divide(1.0, P[:, 2])
        ex = P[:, 0] * inv_w
        ex -= dst_t[0]
        ex *= ex
        ey = np.multiply(P[:, 1], inv_w, out=inv_w)
        ey -= dst_t[1]
        ey *= ey
        ex += ey
    return ex


def transfer_error(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """One-way transfer error ``‖dst − π(H src)‖²`` (squared, in dst units).

    Parameters
    ----------
    H : (3, 3) or (B, 3, 3) ndarray
    src, dst : (N, 2) ndarray

    Returns
    -------
    (N,) or (B, N) ndarray
        Squared distances; ``inf`` where a point maps to infinity.
    """
    H = np.asarray(H, dtype=np.float64)
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    e = transfer_error_t(H.reshape(-1, 3, 3), homogeneous_t(src), dst.T)
    e = np.where(np.isfinite(e), e, np.inf)
    return e[0] if H.ndim == 2 else e


def symmetric_transfer_error(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Symmetric transfer error ``‖dst − π(H src)‖² + ‖src − π(H⁻¹ dst)‖²`` (squared).

    Shapes as in :func:`transfer_error`.  Singular hypotheses give ``inf``.
    """
    H = np.asarray(H, dtype=np.float64)
    fwd = transfer_error(H, src, dst)
    with np.errstate(all="ignore"):
        try:
            Hinv = np.linalg.inv(H)
        except np.linalg.LinAlgError:
            return np.full_like(fwd, np.inf)
    return fwd + transfer_error(Hinv, dst, src)


def sampson_error(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Sampson (first-order geometric) error of the homography constraint (squared).

    For the two algebraic residuals ``e = (x' c − a, y' c − b)`` with ``(a, b, c) = H x``, this is
    ``eᵀ (J Jᵀ)⁻¹ e`` where ``J`` is the 2×4 Jacobian of ``e`` with respect to ``(x, y, x', y')``
    (Hartley & Zisserman, §4.2.6).  It approximates the Gold Standard (reprojection) error, which
    distributes the error over both images.  Shapes as in :func:`transfer_error`.
    """
    H = np.asarray(H, dtype=np.float64)[..., None]
    x, y = src[:, 0], src[:, 1]
    xp, yp = dst[:, 0], dst[:, 1]
    a = H[..., 0, 0, :] * x + H[..., 0, 1, :] * y + H[..., 0, 2, :]
    b = H[..., 1, 0, :] * x + H[..., 1, 1, :] * y + H[..., 1, 2, :]
    c = H[..., 2, 0, :] * x + H[..., 2, 1, :] * y + H[..., 2, 2, :]
    e1 = xp * c - a
    e2 = yp * c - b
    j11 = xp * H[..., 2, 0, :] - H[..., 0, 0, :]
    j12 = xp * H[..., 2, 1, :] - H[..., 0, 1, :]
    j21 = yp * H[..., 2, 0, :] - H[..., 1, 0, :]
    j22 = yp * H[..., 2, 1, :] - H[..., 1, 1, :]
    c2 = c * c
    m11 = j11 * j11 + j12 * j12 + c2
    m22 = j21 * j21 + j22 * j22 + c2
    m12 = j11 * j21 + j12 * j22
    det = m11 * m22 - m12 * m12
    with np.errstate(divide="ignore", invalid="ignore"):
        err = (m22 * e1 * e1 - 2 * m12 * e1 * e2 + m11 * e2 * e2) / det
    return np.where(np.isfinite(err), err, np.inf)
