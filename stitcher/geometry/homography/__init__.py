"""Homography estimation, written here (no OpenCV / scikit-image estimators).

Conventions
-----------
* Points are ``(N, 2)`` float64 arrays of pixel coordinates ``(x, y)``; pixel centres at integers.
* A homography ``H`` is a ``(3, 3)`` float64 array mapping ``src -> dst``:
  ``dst ~ H @ [x, y, 1]``. Stacks of hypotheses are ``(B, 3, 3)``.
* Every residual function returns **squared** distances in the units of the input points
  (pixels² for pixel input), shape ``(N,)`` for one ``H`` or ``(B, N)`` for a stack.

The modules, in the order an estimate uses them: :mod:`.solvers` (Hartley normalisation, the
normalised DLT, the batched 4-point minimal solver), :mod:`.residuals` (transfer, symmetric
transfer, Sampson), :mod:`.refinement` (Levenberg–Marquardt on the symmetric transfer error) and
:mod:`.estimation` (the RANSAC estimator, :func:`find_homography`, :func:`refit_homography`).
"""

from .estimation import HomographyEstimator, HomographyFit, find_homography, refit_homography
from .refinement import RefineResult, refine_lm
from .residuals import sampson_error, symmetric_transfer_error, transfer_error
from .solvers import apply_homography, dlt, hartley_normalize, normalize_h, solve_minimal

__all__ = [
    "hartley_normalize",
    "dlt",
    "solve_minimal",
    "transfer_error",
    "symmetric_transfer_error",
    "sampson_error",
    "refine_lm",
    "RefineResult",
    "apply_homography",
    "normalize_h",
    "HomographyEstimator",
    "HomographyFit",
    "find_homography",
    "refit_homography",
]
