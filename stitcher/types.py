"""Small frozen dataclasses passed between the pipeline stages.

All coordinates are float64 full-resolution pixels (x, y) with pixel centres at integers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Features", "Matches"]


@dataclass(frozen=True)
class Features:
    """Keypoints and descriptors of one image.

    Attributes
    ----------
    index : int
        Position of the image in the input list.
    keypoints : (N, 2) float64 ndarray
        (x, y) in full-resolution pixels.
    descriptors : (N, D) ndarray
        float32 (SIFT) or uint8 (binary: ORB, AKAZE).
    work_scale : float
        Scale at which the features were detected (work pixels = full pixels × work_scale).
    binary : bool
        True when descriptors are compared by Hamming distance.
    """

    index: int
    keypoints: np.ndarray
    descriptors: np.ndarray
    work_scale: float = 1.0
    binary: bool = False

    def __len__(self) -> int:
        return len(self.keypoints)


@dataclass(frozen=True)
class Matches:
    """Putative correspondences between image ``i`` and image ``j``.

    Attributes
    ----------
    i, j : int
        Image indices.
    pairs : (M, 2) int64 ndarray
        Rows ``(keypoint index in i, keypoint index in j)``.
    scores : (M,) float64 ndarray
        Lowe ratio (best / second-best distance), lower is better; feeds PROSAC ordering.
    """

    i: int
    j: int
    pairs: np.ndarray
    scores: np.ndarray

    def __len__(self) -> int:
        return len(self.pairs)

    def points(self, fi: Features, fj: Features) -> tuple[np.ndarray, np.ndarray]:
        """Matched (x, y) coordinates ``(src in i, dst in j)``, each (M, 2)."""
        return fi.keypoints[self.pairs[:, 0]], fj.keypoints[self.pairs[:, 1]]
