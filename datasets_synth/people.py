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
a panorama of the set with the people removed should match it.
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


def people_measures(folder: str | Path, truth: dict, rays: np.ndarray, view: str, image: np.ndarray,
                    mask: np.ndarray) -> dict:
    """How a panorama of a people set shows the people, against the truth.

    ``rays`` (h, w, 3): the viewing direction of each of the panorama's pixels in the camera
    frame of image ``view``; ``image`` (h, w, 3) uint8 RGB, ``mask`` (h, w) bool its coverage.

    Every place where some view shows a person (its labels carried into the panorama through the
    view's true camera) is judged where that person's colour differs from the empty scene's by
    more than 40 levels: the panorama's pixel P, after one global gain, is read as the blend
    α·O + (1 − α)·B of the person O (the view's pixel) and the empty scene B, α by least squares.

    Returns ``ghost_ratio`` (the share of judged pixels with 0.1 < α < 0.9: half-blended),
    ``shown`` (person instances — a person in one view — more than 90 % shown), ``cut``
    (instances 10–90 % shown: a seam through them), ``doubled`` (people with two instances
    shown), ``instances`` (instances with 200 judged pixels or more) and ``judged`` (pixels)."""
    from .render import true_view

    folder = Path(folder)
    h, w = image.shape[:2]
    world = rays.reshape(-1, 3) @ np.asarray(truth["images"][view]["R"])
    background = true_view(truth, rays, view).reshape(-1, 3)
    P = image.reshape(-1, 3).astype(np.float32)
    inside = mask.ravel()
    W, H = truth["size"]
    anyone = np.zeros(len(world), bool)
    per = []  # (view index, labels at the panorama's pixels, the view's colours there)
    for k, name in enumerate(truth["order"]):
        t = truth["images"][name]
        c = world @ np.asarray(t["R"]).T
        front = c[:, 2] > 1e-6
        pix = np.full((len(c), 2), -1.0, np.float32)
        pix[front] = (c[front] @ np.asarray(t["K"]).T)[:, :2] / c[front, 2:3]
        mx, my = pix[:, 0].reshape(h, w), pix[:, 1].reshape(h, w)
        labels = cv2.imread(str(folder / "people" / name), cv2.IMREAD_UNCHANGED)
        lab = cv2.remap(labels, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0).ravel()
        if not lab.any():
            continue
        shot = cv2.imread(str(folder / name), cv2.IMREAD_COLOR)[..., ::-1]
        colour = cv2.remap(shot, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT).reshape(-1, 3)
        per.append((k, lab, colour.astype(np.float32) / np.float32(t["gain"])))
        anyone |= lab > 0
    plain = inside & ~anyone & (background.min(1) > 20)
    gain = float(np.median((P[plain] / np.maximum(background[plain], 1e-3)).mean(1))) if plain.any() else 1.0
    out = {"ghost_ratio": 0.0, "shown": 0, "cut": 0, "doubled": 0, "instances": 0, "judged": 0}
    ghosts = judged = 0
    shown_by_person: dict[int, int] = {}
    for k, lab, O in per:
        for j in np.unique(lab[lab > 0]):
            at = (lab == j) & inside
            diff = O[at] - background[at]
            norm = (diff**2).sum(1)
            ok = norm > 40.0**2
            if ok.sum() < 200:
                continue
            alpha = ((P[at][ok] / gain - background[at][ok]) * diff[ok]).sum(1) / norm[ok]
            ghosts += int(((alpha > 0.1) & (alpha < 0.9)).sum())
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
