"""Moving people: a rotating set with person-like objects that stand somewhere else in every shot.

The set is :func:`datasets_synth.render.render_rotating`'s (real photographic texture, gains,
noise), rendered once empty; then each of ``people`` objects — an upright figure (a head and a
body, striped, in a colour of its own, sized in degrees so it is the same size in every view) —
is drawn into every view at its world position in that shot, which moves by ``step_deg`` of
longitude (and a little latitude) from shot to shot, as someone walking through does.

Written beside the views (``out``):

- ``empty/NAME``: each view without the people (the same gain and noise): the truth for
  removing them;
- ``people/NAME``: each view's labels (uint8 PNG): 0 where no one is, j + 1 where person j is;
- ``truth.json``: the rotating set's truth plus ``people``: per person its world path
  (longitude and latitude in degrees, per shot, in the order of ``truth["order"]``) and per view
  the box (x, y, w, h) of each person in it.

The empty scene as a panorama is :func:`datasets_synth.render.true_view` (the texture at gain 1):
a panorama of the set with the people removed should match it.  :func:`paste_people` pastes the
same figures into real photos instead; :func:`figure_measures` reads any panorama of either
against its empty views.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .render import RotatingSpec, render_rotating


@dataclass(frozen=True)
class PeopleSpec:
    """``rotating``: the set (its views, overlap, size, seed); ``people``: how many walk through;
    ``height_deg``: a person's height as an angle; ``step_deg``: how far a person moves between
    consecutive shots (longitude); ``seed``: where they stand and their colours."""

    rotating: RotatingSpec = field(default_factory=lambda: RotatingSpec(views=6, step_deg=20.0, size=(640, 480),
                                                                        focal=600.0, seed=3))
    people: int = 3
    height_deg: float = 14.0
    step_deg: float = 8.0
    seed: int = 0


def _figure(h: int, w: int, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A person-like figure of h × w pixels: its RGB (h, w, 3) uint8 and its mask (h, w) bool."""
    mask = np.zeros((h, w), np.uint8)
    head = max(2, h // 8)
    cv2.circle(mask, (w // 2, head), head, 1, -1)
    cv2.ellipse(mask, (w // 2, head * 2 + (h - head * 2) // 2), (max(1, w // 2 - 1), max(1, (h - head * 2) // 2)),
                0, 0, 360, 1, -1)
    img = np.empty((h, w, 3), np.float32)
    img[...] = rgb
    img[::6] *= 0.45  # stripes: the figure has edges of its own
    return np.clip(img, 0, 255).astype(np.uint8), mask.astype(bool)


def render_people(out: str | Path, spec: PeopleSpec = PeopleSpec()) -> dict:
    """Render the set into ``out`` (see the module's docstring); returns (and writes) the truth."""
    out = Path(out)
    truth = render_rotating(out, spec.rotating)
    rng = np.random.default_rng(spec.seed + 17)
    names = sorted(truth["images"], key=lambda n: truth["images"][n]["yaw_deg"])
    yaws = [truth["images"][n]["yaw_deg"] for n in names]
    w, h = truth["size"]
    (out / "empty").mkdir(exist_ok=True)
    (out / "people").mkdir(exist_ok=True)
    people = []
    for j in range(spec.people):
        # each starts somewhere views overlap and walks one way or the other
        lon0 = float(rng.uniform(min(yaws), max(yaws)))
        lat0 = float(rng.uniform(-3.0, 6.0))
        direction = 1.0 if rng.random() < 0.5 else -1.0
        colour = rng.uniform(40, 235, 3)
        path = [(lon0 + direction * spec.step_deg * (k - len(names) / 2), lat0 + 0.5 * np.sin(k))
                for k in range(len(names))]
        people.append({"colour": colour.round(1).tolist(), "path_deg": [list(map(float, p)) for p in path]})
    views = {}
    for k, name in enumerate(names):
        img = cv2.imread(str(out / name), cv2.IMREAD_COLOR)[..., ::-1].copy()
        cv2.imwrite(str(out / "empty" / name), img[..., ::-1])
        t = truth["images"][name]
        K, R = np.asarray(t["K"]), np.asarray(t["R"])
        labels = np.zeros((h, w), np.uint8)
        noise = np.random.default_rng(spec.seed * 1000 + k)
        boxes = []
        for j, p in enumerate(people):
            lon, lat = np.radians(p["path_deg"][k])
            d = np.array([np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)])  # world, y down
            c = R @ d
            if c[2] <= 0.2:
                continue
            x, y = (K @ (c / c[2]))[:2]
            ph = int(round(K[0, 0] * np.radians(spec.height_deg)))
            pw = max(3, ph // 3)
            x0, y0 = int(round(x - pw / 2)), int(round(y - ph / 2))
            xa, ya, xb, yb = max(0, x0), max(0, y0), min(w, x0 + pw), min(h, y0 + ph)
            if xb - xa < pw // 2 or yb - ya < ph // 2:
                continue  # mostly outside this view
            fig, m = _figure(ph, pw, np.asarray(p["colour"]) * t["gain"])
            fig, m = fig[ya - y0:yb - y0, xa - x0:xb - x0], m[ya - y0:yb - y0, xa - x0:xb - x0]
            shown = np.clip(fig.astype(np.float32) + noise.normal(0, spec.rotating.noise, fig.shape), 0, 255)
            region = img[ya:yb, xa:xb]
            region[m] = np.rint(shown[m]).astype(np.uint8)
            labels[ya:yb, xa:xb][m & (labels[ya:yb, xa:xb] == 0)] = j + 1
            boxes.append({"person": j, "box": [xa, ya, xb - xa, yb - ya]})
        cv2.imwrite(str(out / name), img[..., ::-1])
        cv2.imwrite(str(out / "people" / name), labels)
        views[name] = boxes
    truth["order"] = names
    truth["people"] = {"objects": people, "views": views, "height_deg": spec.height_deg, "step_deg": spec.step_deg}
    (out / "truth.json").write_text(json.dumps(truth, indent=2))
    return truth


def paste_people(files, out: str | Path, people: int = 3, height: float = 0.3, seed: int = 0) -> dict:
    """Real photos with person-like figures pasted in, each somewhere else in every shot.

    Into each photo of ``files`` (in that order), ``people`` figures (:func:`_figure`, ``height``
    × the photo's height tall, one colour per person) are pasted at places drawn anew for every
    shot, so that where two photos overlap one shows a figure where the other shows the scene.
    Written into ``out`` as PNG (lossless, so that outside the figures a photo is its original
    exactly): the photos, ``empty/NAME`` (the originals), ``people/NAME`` (labels: j + 1 where
    person j is) and ``truth.json`` (``order``, and per view the figures' boxes); returns it."""
    out = Path(out)
    (out / "empty").mkdir(parents=True, exist_ok=True)
    (out / "people").mkdir(exist_ok=True)
    rng = np.random.default_rng(seed + 29)
    colours = rng.uniform(40, 235, (people, 3))
    order, views = [], {}
    for f in files:
        from stitcher.io import read_image

        img = np.asarray(read_image(f).pixels)
        if img.dtype != np.uint8:
            img = np.clip(np.rint(img.astype(np.float64) * (255.0 / np.iinfo(img.dtype).max
                                                            if img.dtype.kind in "ui" else 255.0)), 0, 255)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        img = np.ascontiguousarray(img[..., :3]).astype(np.uint8)
        name = Path(f).stem + ".png"
        cv2.imwrite(str(out / "empty" / name), img[..., ::-1])
        h, w = img.shape[:2]
        ph = max(12, int(round(height * h)))
        pw = max(4, ph // 3)
        labels = np.zeros((h, w), np.uint8)
        boxes = []
        for j in range(people):
            x0, y0 = int(rng.integers(0, max(1, w - pw))), int(rng.integers(0, max(1, h - ph)))
            fig, m = _figure(ph, pw, colours[j])
            region = img[y0:y0 + ph, x0:x0 + pw]
            m = m[:region.shape[0], :region.shape[1]]
            region[m] = fig[:region.shape[0], :region.shape[1]][m]
            labels[y0:y0 + ph, x0:x0 + pw][m & (labels[y0:y0 + ph, x0:x0 + pw] == 0)] = j + 1
            boxes.append({"person": j, "box": [x0, y0, pw, ph]})
        cv2.imwrite(str(out / name), img[..., ::-1])
        cv2.imwrite(str(out / "people" / name), labels)
        order.append(name)
        views[name] = boxes
    truth = {"order": order, "people": {"views": views, "height": height}}
    (out / "truth.json").write_text(json.dumps(truth, indent=2))
    return truth


def view_positions(truth: dict, rays: np.ndarray, view: str) -> dict:
    """Per view name of a rendered set, the (x, y) positions ((n, 2) float64, −1 behind the
    camera) in that view, through its true camera, of ``rays`` ((h, w, 3) viewing directions in
    the camera frame of image ``view``; n = h·w)."""
    world = rays.reshape(-1, 3) @ np.asarray(truth["images"][view]["R"])
    out = {}
    for name in truth["order"]:
        t = truth["images"][name]
        c = world @ np.asarray(t["R"]).T
        front = c[:, 2] > 1e-6
        pix = np.full((len(c), 2), -1.0)
        pix[front] = (c[front] @ np.asarray(t["K"]).T)[:, :2] / c[front, 2:3]
        out[name] = pix
    return out


def views_covering(truth: dict, rays: np.ndarray, view: str) -> np.ndarray:
    """(h, w) int32: how many views of a rendered set see each of ``rays`` (as in
    :func:`view_positions`) inside their frames."""
    W, H = truth["size"]
    count = np.zeros(rays.shape[:2], np.int32).reshape(-1)
    for p in view_positions(truth, rays, view).values():
        count += (p[:, 0] >= 0) & (p[:, 0] <= W - 1) & (p[:, 1] >= 0) & (p[:, 1] <= H - 1)
    return count.reshape(rays.shape[:2])


def people_measures(folder: str | Path, truth: dict, rays: np.ndarray, view: str, image: np.ndarray,
                    mask: np.ndarray, ghosts_out: np.ndarray | None = None, smooth: float = 1.0) -> dict:
    """How a panorama of a rendered people set shows the people, against the truth: the views'
    pixels at the panorama's pixels through their true cameras (``rays`` (h, w, 3): the viewing
    direction of each of the panorama's pixels in the camera frame of image ``view``), then
    :func:`figure_measures`."""
    h, w = image.shape[:2]
    tables = {name: (p[:, 0].astype(np.float32).reshape(h, w), p[:, 1].astype(np.float32).reshape(h, w))
              for name, p in view_positions(truth, rays, view).items()}
    return figure_measures(folder, tables, image, mask, ghosts_out, smooth)


def figure_measures(folder: str | Path, tables: dict, image: np.ndarray, mask: np.ndarray,
                    ghosts_out: np.ndarray | None = None, smooth: float = 1.0) -> dict:
    """How a panorama shows the people of a people set (rendered, or pasted into real photos).

    ``tables``: per view name, the (x, y) positions in that view (each (h, w) float32, off the
    view where it does not reach) of the panorama's pixels; ``image`` (h, w, 3) uint8 RGB,
    ``mask`` (h, w) bool its coverage.

    Every place where some view shows a person (its labels carried into the panorama) is judged
    where that person's colour differs from the view's empty scene (``empty/NAME``) by more than
    40 levels and 4 times the scene's texture there (its local standard deviation: where the
    scene is busy, a registration a pixel off changes B as much), and no other view shows
    someone there: the panorama's pixel P, after the
    panorama's gain against that view there (P / B where no one is, spread smoothly), is read as
    the blend
    α·O + (1 − α)·B of the person O (the view's pixel) and the empty scene B, α by least squares.
    All images are smoothed first (Gaussian of σ = ``smooth`` panorama pixels, within the
    panorama's coverage), so that the fraction of a pixel a panorama's registration may be off
    by at a sharp edge is not read as a blend.

    Returns ``ghost_ratio`` (the share of judged pixels with 0.1 < α < 0.9: half-blended),
    ``shown`` (person instances — a person in one view — more than 90 % shown), ``cut``
    (instances 10–90 % shown: a seam through them), ``doubled`` (people with two instances
    shown), ``instances`` (instances with 200 judged pixels or more) and ``judged`` (pixels).
    ``ghosts_out`` ((h, w) uint8, optional) is set to 1 at judged pixels, 2 at half-blended ones."""
    folder = Path(folder)
    h, w = image.shape[:2]
    cover = mask.astype(np.float32)
    norm_cover = cv2.GaussianBlur(cover, (0, 0), smooth) if smooth > 0 else cover

    def smoothed(a: np.ndarray) -> np.ndarray:
        a = a.astype(np.float32)
        if smooth <= 0:
            return a.reshape(-1, 3)
        b = cv2.GaussianBlur(a * cover[..., None], (0, 0), smooth) / np.maximum(norm_cover, 1e-6)[..., None]
        return b.reshape(-1, 3)

    P = smoothed(image)
    inside = mask.ravel()
    anyone = np.zeros(h * w, bool)
    crowd = np.zeros(h * w, np.int32)  # how many views show someone there
    per = []  # (labels at the panorama's pixels, the view's colours there, its empty scene there)
    for name, (mx, my) in tables.items():
        mx, my = np.asarray(mx, np.float32), np.asarray(my, np.float32)
        labels = cv2.imread(str(folder / "people" / name), cv2.IMREAD_UNCHANGED)
        lab = cv2.remap(labels, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0).ravel()
        if not lab.any():
            continue
        shot = cv2.imread(str(folder / name), cv2.IMREAD_COLOR)[..., ::-1]
        empty = cv2.imread(str(folder / "empty" / name), cv2.IMREAD_COLOR)[..., ::-1]
        colour = smoothed(cv2.remap(shot, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT))
        scene = smoothed(cv2.remap(empty, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT))
        per.append((lab, colour, scene))
        anyone |= lab > 0
        crowd += lab > 0
    out = {"ghost_ratio": 0.0, "shown": 0, "cut": 0, "doubled": 0, "instances": 0, "judged": 0}
    ghosts = judged = 0
    shown_by_person: dict[int, int] = {}
    for lab, O, B in per:
        # the panorama's gain against this view: P / B where no one is, spread smoothly over the
        # places someone is (normalised convolution, σ 25 px): exposure compensation, vignetting
        # and the blend vary over a panorama
        plain = inside & ~anyone & (B.min(1) > 20) & (B.mean(1) > 50)  # dark pixels' ratios are noise
        ratio = np.where(plain, np.clip(P.sum(1) / np.maximum(B.sum(1), 1e-3), 0.25, 4.0), 0.0)
        ratio = ratio.astype(np.float32).reshape(h, w)
        weight = cv2.GaussianBlur(plain.astype(np.float32).reshape(h, w), (0, 0), 25.0)
        field = (cv2.GaussianBlur(ratio, (0, 0), 25.0) / np.maximum(weight, 1e-9)).ravel()
        weight = weight.ravel()
        # the scene's texture (local standard deviation, 7 × 7): where it is strong a registration
        # off by a pixel moves B by as much, which is no blend
        grey = B.mean(1).reshape(h, w)
        mean = cv2.blur(grey, (7, 7))
        texture = np.sqrt(np.maximum(cv2.blur(grey * grey, (7, 7)) - mean * mean, 0.0)).ravel()
        for j in np.unique(lab[lab > 0]):
            # judged where no other view shows someone (there the panorama may rightly show
            # either) and the gain is known from near by
            at = (lab == j) & inside & (crowd == 1) & (weight > 1e-4)
            if not at.any():
                continue
            g = field[at][:, None]
            diff = O[at] - B[at]
            norm = (diff**2).sum(1)
            ok = norm > np.maximum(40.0, 4.0 * texture[at]) ** 2
            if ok.sum() < 200:
                continue
            alpha = ((P[at][ok] / g[ok] - B[at][ok]) * diff[ok]).sum(1) / norm[ok]
            half = (alpha > 0.1) & (alpha < 0.9)
            ghosts += int(half.sum())
            if ghosts_out is not None:
                flat = ghosts_out.reshape(-1)
                where = np.flatnonzero(at)[ok]
                flat[where] = np.maximum(flat[where], np.where(half, 2, 1).astype(np.uint8))
            judged += int(ok.sum())
            f = float((alpha > 0.5).mean())
            out["instances"] += 1
            if f > 0.9:
                out["shown"] += 1
                shown_by_person[int(j)] = shown_by_person.get(int(j), 0) + 1
            elif f > 0.1:
                out["cut"] += 1
    out["ghost_ratio"] = ghosts / judged if judged else 0.0
    out["judged"] = judged
    out["doubled"] = sum(1 for n in shown_by_person.values() if n > 1)
    return out
