"""Projections: how the world of a panorama is laid out on its flat canvas.

A projection maps homogeneous world coordinates (N, 3) to its own 2-D coordinates ``uv`` (N, 2)
(``forward``) and back (``inverse``).  A canvas samples those coordinates: canvas pixel (c, r) is
``uv = offset + (c, r) / scale`` (:class:`stitcher.compositing.warping.Canvas`).  Canvas planning, rendering
and the report all go through these objects.

A projection may also limit what it can hold (:meth:`Projection.fit`): a plane cannot show a
view at 90° from its axis and magnifies views well before that, so the plane leaves such images
out; projections of the whole sphere hold every view.

Under the homography model the world is the reference image's pixel plane (x, y, 1), and the
plane projection's coordinates are reference-image pixels.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping

import numpy as np

from .transforms import Transform

__all__ = ["Projection", "PlaneProjection", "CylindricalProjection", "SphericalProjection", "StereographicProjection",
           "PROJECTIONS", "outline", "plane_stretch", "periodic_extent", "turn_coverage", "field_of_view"]


def outline(shape: tuple[int, int], per_edge: int = 16) -> np.ndarray:
    """Points (4·per_edge, 2) along the border of an image of ``shape`` (h, w), clockwise."""
    h, w = shape
    t = np.linspace(0.0, 1.0, per_edge, endpoint=False)
    top = np.c_[t * (w - 1), np.zeros_like(t)]
    right = np.c_[np.full_like(t, w - 1), t * (h - 1)]
    bottom = np.c_[(1 - t) * (w - 1), np.full_like(t, h - 1)]
    left = np.c_[np.zeros_like(t), (1 - t) * (h - 1)]
    return np.concatenate([top, right, bottom, left])


def magnification(H: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous depth ``w`` and local area magnification ``det H / w³`` of the homography ``H``
    at the points ``pts`` (N, 2); both (N,)."""
    w = H[2, 0] * pts[:, 0] + H[2, 1] * pts[:, 1] + H[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return w, np.linalg.det(H) / w**3


def plane_stretch(H: np.ndarray, shape: tuple[int, int]) -> float:
    """Largest local area magnification of an image mapped onto a plane by ``H``.

    Evaluated along the image's outline (the extremes of a projective map over a convex region lie
    on its border): ``det H / w³``.  ``inf`` when part of the image lies beyond the plane's horizon
    or is mirrored (a negative magnification).
    """
    w, mag = magnification(H, outline(shape))
    if np.any(w <= 0):
        return float("inf")
    return float(mag.max()) if np.all(mag > 0) else float("inf")


class Projection(ABC):
    """A projection of the world onto a panorama's 2-D coordinates ``uv``."""

    #: Its name in the report and on the command line.
    name: str = ""
    #: True when u is an angle around the vertical axis (a full turn is 2π wide and wraps).
    periodic: bool = False

    @abstractmethod
    def forward(self, X: np.ndarray) -> np.ndarray:
        """World coordinates (N, 3) → ``uv`` (N, 2); NaN for directions it cannot show."""

    @abstractmethod
    def inverse(self, uv: np.ndarray) -> np.ndarray:
        """``uv`` (N, 2) → world coordinates (N, 3) (any positive scale)."""

    def homography(self, transform: Transform) -> np.ndarray | None:
        """The (3, 3) map from the image's pixels to ``uv`` when it is a homography, else None
        (then maps are computed point by point through the world)."""
        return None

    def grid(self, us: np.ndarray, vs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World directions of the grid ``uv = (us[c], vs[r])``: three float32 (len(vs), len(us))
        arrays X, Y, Z (remap tables are computed from them)."""
        u, v = np.meshgrid(us, vs)
        X = self.inverse(np.c_[u.ravel(), v.ravel()]).astype(np.float32)
        return tuple(X[:, k].reshape(u.shape) for k in range(3))

    def separable(self, us: np.ndarray, vs: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The grid's directions as sums ``cols[:, c] + rows[:, r]`` ((3, len(us)), (3, len(vs)),
        any positive scale per direction) when the projection has that form, else None."""
        return None

    def image_points(self, transform: Transform, points: np.ndarray) -> np.ndarray:
        """Image pixels (N, 2) → ``uv`` (N, 2) (NaN where not shown)."""
        return self.forward(transform.to_world(points))

    def fit(self, transforms: Mapping[int, Transform], shapes) -> tuple[dict, dict[int, float]]:
        """Split the images into those this projection can hold and those it cannot.

        Returns ``(kept transforms, {left-out index: measure})``; this base holds every image.
        """
        return dict(transforms), {}

    def hold(self, transforms: Mapping[int, Transform], shapes) -> tuple[int, float]:
        """How well this projection holds a set: ``(images held, worst measure among them)``
        (a plane: the largest stretch; lower is better)."""
        return len(transforms), 0.0


class PlaneProjection(Projection):
    """The flat (rectilinear) panorama: the world seen on one plane, ``uv`` = that plane's pixels.

    Parameters
    ----------
    max_stretch : float
        Its limit (:meth:`fit`): images that it would magnify more than this in area are left out,
        and so is any image crossing its horizon.  A rotating camera's view at angle θ from the
        plane's axis is magnified about 1/cos³θ and crosses the horizon at 90°; 30 is about 72°.
    to_plane : (3, 3) ndarray, optional
        World → plane pixels (default: the identity, the homography model's world).
    """

    name = "plane"

    def __init__(self, max_stretch: float = float("inf"), to_plane: np.ndarray | None = None) -> None:
        self.max_stretch = float(max_stretch)
        self.to_plane = None if to_plane is None else np.asarray(to_plane, dtype=np.float64)

    def forward(self, X: np.ndarray) -> np.ndarray:
        q = np.asarray(X, dtype=np.float64)
        if self.to_plane is not None:
            q = q @ self.to_plane.T
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = q[:, :2] / q[:, 2:3]
        uv[q[:, 2] <= 0] = np.nan  # behind the plane: not shown
        return uv

    def inverse(self, uv: np.ndarray) -> np.ndarray:
        p = np.c_[np.asarray(uv, dtype=np.float64), np.ones(len(uv))]
        return p if self.to_plane is None else p @ np.linalg.inv(self.to_plane).T

    def homography(self, transform: Transform) -> np.ndarray | None:
        M = transform.linear
        if M is None:
            return None
        return M if self.to_plane is None else self.to_plane @ M

    def image_points(self, transform: Transform, points: np.ndarray) -> np.ndarray:
        H = self.homography(transform)
        if H is None:
            return super().image_points(transform, points)
        q = np.c_[points, np.ones(len(points))] @ H.T
        return q[:, :2] / np.where(q[:, 2:] <= 0, np.nan, q[:, 2:])

    def stretch(self, transform: Transform, shape: tuple[int, int]) -> float:
        """The largest area magnification of an image on this plane (inf beyond its horizon);
        a camera with lens distortion is judged by its pinhole part."""
        H = self.homography(transform)
        if H is None:
            M = getattr(transform, "pinhole", None)
            if M is None:
                raise NotImplementedError("the plane's stretch of a non-linear transform")
            H = M if self.to_plane is None else self.to_plane @ M
        return plane_stretch(H, shape)

    def hold(self, transforms: Mapping[int, Transform], shapes) -> tuple[int, float]:
        held = [x for x in (self.stretch(t, shapes[k]) for k, t in transforms.items()) if x <= self.max_stretch]
        return len(held), max(held, default=float("inf"))

    def fit(self, transforms: Mapping[int, Transform], shapes) -> tuple[dict, dict[int, float]]:
        kept, dropped = {}, {}
        for k, t in transforms.items():
            st = self.stretch(t, shapes[k])
            if st <= self.max_stretch:
                kept[k] = t
            else:
                dropped[k] = st
        return kept, dropped


def _unit(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return X / np.linalg.norm(X, axis=1, keepdims=True)


class CylindricalProjection(Projection):
    """A cylinder around the vertical axis: ``uv = (θ, h)`` with θ = atan2(X, Z) (radians, the
    turn) and h = Y / √(X² + Z²) (the height on a unit cylinder, y down); periodic in θ."""

    name = "cylindrical"
    periodic = True

    def forward(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        rho = np.hypot(X[:, 0], X[:, 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.c_[np.arctan2(X[:, 0], X[:, 2]), X[:, 1] / rho]
        uv[~(rho > 1e-12 * np.abs(X).max(axis=1, initial=0))] = np.nan
        return uv

    def inverse(self, uv: np.ndarray) -> np.ndarray:
        t, h = uv[:, 0], uv[:, 1]
        return np.c_[np.sin(t), h, np.cos(t)]

    def grid(self, us, vs):
        us, vs = np.asarray(us, np.float32), np.asarray(vs, np.float32)
        shape = (len(vs), len(us))
        return (np.broadcast_to(np.sin(us)[None, :], shape), np.broadcast_to(vs[:, None], shape),
                np.broadcast_to(np.cos(us)[None, :], shape))

    def separable(self, us, vs):
        # (sin u, h, cos u) = (sin u, 0, cos u) + (0, h, 0)
        us, vs = np.asarray(us, np.float64), np.asarray(vs, np.float64)
        return (np.stack([np.sin(us), np.zeros_like(us), np.cos(us)]),
                np.stack([np.zeros_like(vs), vs, np.zeros_like(vs)]))


class SphericalProjection(Projection):
    """Longitude and latitude: ``uv = (θ, φ)`` with θ = atan2(X, Z) and φ = atan2(Y, √(X² + Z²))
    (radians, y down); periodic in θ, the whole sphere on a 2π × π window."""

    name = "spherical"
    periodic = True

    def forward(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        return np.c_[np.arctan2(X[:, 0], X[:, 2]), np.arctan2(X[:, 1], np.hypot(X[:, 0], X[:, 2]))]

    def inverse(self, uv: np.ndarray) -> np.ndarray:
        t, p = uv[:, 0], uv[:, 1]
        c = np.cos(p)
        return np.c_[np.sin(t) * c, np.sin(p), np.cos(t) * c]

    def grid(self, us, vs):
        us, vs = np.asarray(us, np.float32), np.asarray(vs, np.float32)
        c = np.cos(vs)[:, None]
        return np.sin(us)[None, :] * c, np.broadcast_to(np.sin(vs)[:, None], (len(vs), len(us))), np.cos(us)[None, :] * c

    def separable(self, us, vs):
        # (sin θ cos φ, sin φ, cos θ cos φ) ∝ (sin θ, 0, cos θ) + (0, tan φ, 0) for |φ| < π/2
        us, vs = np.asarray(us, np.float64), np.asarray(vs, np.float64)
        if np.abs(vs).max(initial=0) >= np.pi / 2 - 1e-6:
            return None  # a pole: the sum form has no scale there
        return (np.stack([np.sin(us), np.zeros_like(us), np.cos(us)]),
                np.stack([np.zeros_like(vs), np.tan(vs), np.zeros_like(vs)]))


class StereographicProjection(Projection):
    """The sphere projected from the point behind the viewer onto the plane touching it ahead:
    ``uv = 2 (X, Y) / (1 + Z)`` for a unit direction (X, Y, Z), (0, 0) straight ahead (+Z), y down.
    Conformal (shapes keep their angles) and holds up to about 300° across; directions more than
    150° from ahead are not shown."""

    name = "stereographic"
    periodic = False
    #: cos of the largest angle from the axis that is shown.
    LIMIT = np.cos(np.radians(150.0))

    def forward(self, X: np.ndarray) -> np.ndarray:
        U = _unit(X)
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = 2.0 * U[:, :2] / (1.0 + U[:, 2:3])
        uv[~(U[:, 2] > self.LIMIT)] = np.nan
        return uv

    def inverse(self, uv: np.ndarray) -> np.ndarray:
        r2 = np.einsum("ij,ij->i", uv, uv)
        return np.c_[4.0 * uv, 4.0 - r2] / (4.0 + r2)[:, None]


#: Outline points per image edge when the projection curves them (wide lenses bend strongly there).
PER_EDGE = 32


def periodic_extent(projection: Projection, transform: Transform, shape) -> tuple[float, float, float, float, bool]:
    """An image's extent in a periodic projection: ``(u_lo, u_hi, v_lo, v_hi, full)`` with u
    unwrapped around the image's centre; ``full`` when the image holds a pole (it spans every u)."""
    h, w = shape[:2]
    uv = projection.image_points(transform, outline(shape, PER_EDGE))
    uc = projection.image_points(transform, np.array([[(w - 1) / 2.0, (h - 1) / 2.0]]))[0, 0]
    u = uc + (uv[:, 0] - uc + np.pi) % (2 * np.pi) - np.pi
    with np.errstate(all="ignore"):
        v_lo, v_hi = float(np.min(uv[:, 1])), float(np.max(uv[:, 1]))
    full = False
    for pole in (-1.0, 1.0):  # straight up, straight down
        with np.errstate(all="ignore"):
            p = transform.from_world(np.array([[0.0, pole, 0.0]]))[0]
        if np.all(np.isfinite(p)) and -0.5 <= p[0] <= w - 0.5 and -0.5 <= p[1] <= h - 0.5:
            full = True
            lim = projection.forward(np.array([[0.0, pole, 1e-9]]))[0, 1]
            v_lo, v_hi = min(v_lo, lim), max(v_hi, lim)
    return float(np.min(u)), float(np.max(u)), v_lo, v_hi, full


def turn_coverage(extents) -> tuple[float, float, bool]:
    """How a set of images' u intervals (``periodic_extent`` results) cover the turn:
    ``(start, gap, full)`` — where the coverage starts after its largest gap (radians, in
    [0, 2π)), that gap, and whether they cover the whole turn (an image holding a pole does)."""
    turn = 2 * np.pi
    if any(e[4] or e[1] - e[0] >= turn for e in extents):
        return 0.0, 0.0, True
    iv = sorted((e[0] % turn, (e[0] % turn) + (e[1] - e[0])) for e in extents)
    gap, start, reach = 0.0, iv[0][0], iv[0][1]
    for lo, hi in iv[1:] + [(iv[0][0] + turn, iv[0][1] + turn)]:
        if lo - reach > gap:
            gap, start = lo - reach, lo % turn
        reach = max(reach, hi)
    return start, gap, gap <= 0.0


def field_of_view(transforms: Mapping[int, Transform], shapes) -> tuple[float, float, bool]:
    """The view a set of cameras covers: ``(horizontal, vertical, full_turn)``, radians, measured
    in longitude and latitude of the (straightened) world."""
    ext = [periodic_extent(SphericalProjection(), t, shapes[k]) for k, t in transforms.items()]
    _, gap, full = turn_coverage(ext)
    vertical = float(max(e[3] for e in ext) - min(e[2] for e in ext))
    return 2 * np.pi - gap, vertical, full


#: Projections by name.
PROJECTIONS = {"plane": PlaneProjection, "cylindrical": CylindricalProjection, "spherical": SphericalProjection,
               "stereographic": StereographicProjection}


#: Below this view (both ways, degrees) a rotation-model panorama is flat; a wider strip is
#: cylindrical, a taller or full-turn set spherical.
NARROW_DEG = 100.0


def choose_projection(alignment, shapes, config) -> tuple[Projection, str]:
    """The projection to render an alignment with, and why (``config.projection``, or from the
    field of view when it is ``"auto"``).

    Under the homography model, the reference image's plane.  Under the rotation model, the plane
    of the reference camera (``uv`` = its pixels), or cylindrical / spherical / stereographic
    around the straightened world's vertical, looking where the reference camera looks.
    """
    if alignment.model != "rotation":
        return PlaneProjection(config.max_stretch), ""
    ref = alignment.transforms[alignment.reference]
    name = config.projection
    why = ""
    if name == "auto":
        h, v, full = field_of_view(alignment.transforms, shapes)
        hd, vd = np.degrees(h), np.degrees(v)
        if full or vd > NARROW_DEG:
            name = "spherical"
        elif hd > NARROW_DEG:
            name = "cylindrical"
        else:
            name = "plane"
        span = "a full turn" if full else f"{hd:.0f}°"
        why = f"{name} projection: the images span {span} across and {vd:.0f}° up and down"
    if name == "plane":
        return PlaneProjection(config.max_stretch, to_plane=np.asarray(ref.K) @ np.asarray(ref.R)), why
    return PROJECTIONS[name](), why


def canvas_scale(alignment, projection: Projection, config) -> float:
    """Canvas pixels per unit of ``uv``: ``config.scale`` on the plane (reference pixels); on the
    other projections ``config.scale`` × the cameras' median focal length, so that pixels keep
    their native size (about f pixels per radian)."""
    if projection.name == "plane":
        return float(config.scale)
    return float(config.scale * np.median([t.focal for t in alignment.transforms.values()]))


def native_scales(alignment, projection: Projection, shapes) -> dict[int, float]:
    """For each image, the canvas scale (pixels per unit of ``uv``) at which its pixels keep their
    own size at its centre: on the plane ``1 / √(area magnification)`` of its map to the plane;
    on the other projections its focal length (pixels per radian at the horizon)."""
    out = {}
    for k, t in alignment.transforms.items():
        if projection.name == "plane":
            H = projection.homography(t)
            if H is None:
                H = projection.to_plane @ t.pinhole if projection.to_plane is not None else t.pinhole
            h, w = shapes[k][:2]
            z, mag = magnification(H, np.array([[(w - 1) / 2.0, (h - 1) / 2.0]]))
            out[k] = float(1.0 / np.sqrt(mag[0])) if z[0] > 0 and mag[0] > 0 else 0.0
        else:
            out[k] = float(t.focal)
    return out
