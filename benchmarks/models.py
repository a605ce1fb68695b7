"""The model choice of ``model="auto"`` on a labelled corpus: which sets are flat mosaics (and
under which map) and which are cameras turning, with the rule's error rates printed beside its
neighbours'.

Corpus: stage grids and scans laid by hand (``datasets_synth.grids``), documents from straight
above and at a slant (``datasets_synth.documents``), rotating renders from wide to telephoto
(``datasets_synth.render``), and the real sets (labels in ``benchmarks/labels/real_sets.json``
and ``SOURCES.md``: newspaper and budapest are scans of flat pages, the rest turning cameras).
Each set is stitched once; the report's ``model_fits_px`` (each model's median transfer error,
solved over all verified pairs) lets every candidate rule be judged on the same evidence.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

#: Parameters per image, for telling a looser choice (affine for a translation grid: right, but
#: less constrained) from an underfit one (translation for a turned scan: wrong).
_ORDER = {"translation": 0, "similarity": 1, "affine": 2, "homography": 3, "rotation": 3}
#: The candidate rules weighed: (factor, margin px).
CANDIDATES = tuple((f, m) for f in (1.0, 1.25, 1.5, 2.0) for m in (0.1, 0.25, 0.5, 1.0))
#: The real sets' labels: the true map between their images.  newspaper: two flat-bed scans of
#: one page (rigid: a similarity).  budapest: views of a map whose pairs' own homographies explain
#: the matches clearly better than affine maps do (median 0.75 px against 1.16), and whose
#: homography panorama the fidelity benchmark scores higher (ssim 0.855 against 0.829): not parallel to
#: the page, whatever OpenCV's samples stitch it with (SCANS mode, affine).
REAL_LABELS = {"newspaper": "similarity", "budapest": "homography"}


def _synthetic(root: Path):
    """(label, set name, files, true model) of every rendered set."""
    from datasets_synth.documents import PlanarSpec, render_planar
    from datasets_synth.grids import GridSpec, render_grid
    from datasets_synth.render import RotatingSpec, render_rotating

    grids = {
        "grid 3x4 texture": (GridSpec(rows=3, cols=4, seed=1), "translation"),
        "grid 4x5 16-bit low range": (GridSpec(rows=4, cols=5, bits=16, peak=3000, vignetting=0.25, seed=2), "translation"),
        "grid 5x5 small overlap": (GridSpec(rows=5, cols=5, tile=(200, 200), overlap=0.1, seed=7), "translation"),
        "grid 3x3 noisy, vignetted": (GridSpec(rows=3, cols=3, noise=4.0, vignetting=0.3, seed=8), "translation"),
        "grid 2x6 jitter 10 px": (GridSpec(rows=2, cols=6, jitter=10.0, seed=9), "translation"),
        "scans 4x5 (1 deg, 1 %)": (GridSpec(rows=4, cols=5, tile=(320, 240), overlap=0.2, rotation_deg=1.0, scale=0.01,
                                            seed=3), "similarity"),
        "scans 3x3 (3 deg)": (GridSpec(rows=3, cols=3, tile=(320, 240), overlap=0.25, rotation_deg=3.0, seed=10),
                              "similarity"),
        "scans 2x4 (0.5 deg, 2 %)": (GridSpec(rows=2, cols=4, tile=(300, 300), overlap=0.2, rotation_deg=0.5, scale=0.02,
                                              seed=11), "similarity"),
    }
    docs = {
        "document above 3x3": PlanarSpec(rows=3, views=3, slant=0.0, overlap=0.3, seed=12),
        "document above 2x3 (turned, raised)": PlanarSpec(rows=2, views=3, slant=0.0, turn_deg=2.0, zoom=0.03,
                                                          overlap=0.35, seed=13),
        "document at a slant 1x3": PlanarSpec(views=3, seed=14),
        "document at a slant 1x5": PlanarSpec(views=5, seed=15, overlap=0.4),
        "document at a slant 3x3": PlanarSpec(rows=3, views=3, overlap=0.35, seed=16),
        "document, slight slant 2x3": PlanarSpec(rows=2, views=3, slant=0.02, overlap=0.35, seed=17),
    }
    turns = {
        "turn 4 views f=600": RotatingSpec(seed=18),
        "turn 6 views f=900": RotatingSpec(views=6, focal=900.0, step_deg=14.0, seed=19),
        "telephoto turn 5 views f=2400": RotatingSpec(views=5, focal=2400.0, step_deg=6.0, jitter_deg=0.5, seed=20),
        "telephoto turn 4 views f=4000": RotatingSpec(views=4, focal=4000.0, step_deg=4.0, jitter_deg=0.3, seed=21),
        "two rows f=500": RotatingSpec(views=5, rows=2, focal=500.0, seed=22),
    }
    for label, (spec, model) in grids.items():
        d = root / label.replace(" ", "_")
        render_grid(d, spec)
        yield label, sorted(d.glob("*.png")), model
    for label, spec in docs.items():
        d = root / label.replace(" ", "_")
        truth = render_planar(d, spec)
        yield label, sorted(d.glob("*.png")), truth["model"]
    for label, spec in turns.items():
        d = root / label.replace(" ", "_")
        render_rotating(d, spec)
        yield label, sorted(p for p in d.glob("*.png") if "distractor" not in p.name), "rotation"


def _real(root: Path | None):
    from .common import set_files

    if root is None:
        return
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        files = set_files(root, d.name)
        if len(files) >= 2:
            yield f"real {d.name}", files, REAL_LABELS.get(d.name, "rotation")


def judge(chosen: str | None, label: str) -> str:
    """``"right"``, ``"looser"`` (a planar model with more parameters than the truth needs),
    ``"underfit"`` (fewer: the maps cannot hold), ``"missed"`` (a flat set given no planar
    model) or ``"false"`` (a planar model for a turning camera or a slanted document)."""
    planar = label in ("translation", "similarity", "affine")
    if chosen is None:
        return "missed" if planar else "right"
    if not planar:
        return "false"
    return "right" if chosen == label else "looser" if _ORDER[chosen] > _ORDER[label] else "underfit"


def bench_models(args) -> int:
    from stitcher import stitch
    from stitcher.errors import StitchError
    from stitcher.registration.planar import PLANAR_FACTOR, PLANAR_MARGIN_PX, planar_choice

    from .common import real_data_dir

    print("# python -m benchmarks models: model=auto's choice on a labelled corpus (true map per set); "
          "fits: median transfer error, px of the feature resolution")
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_models_") as tmp:
        sets = list(_synthetic(Path(tmp))) + list(_real(real_data_dir(getattr(args, "real_data", None))))
        for label, files, truth in sets:
            try:
                pano = stitch(files)
            except StitchError as exc:
                print(f"  {label:38s} truth {truth:11s} stitch failed: {exc.code.value}")
                continue
            a = pano.panoramas[0]
            fits = {k: v for k, v in a.fits.items() if isinstance(v, float)}
            rows.append((label, truth, fits))
            shown = " ".join(f"{k[:5]} {v:.2f}" for k, v in fits.items())
            if a.model == "rotation":  # how long a lens the turning camera needs (focal / image diagonal)
                import numpy as np

                from PIL import Image

                w, h = Image.open(files[a.reference]).size
                shown += f"focal/diagonal {a.transforms[a.reference].K[0, 0] / np.hypot(w, h):.1f}"
            print(f"  {label:38s} truth {truth:11s} chosen {a.model:11s} {len(a.members):2d}/{len(files):<2d} {shown}")
    print(f"# error rates of candidate rules (planar if fit <= factor x homography + margin), over {len(rows)} sets;"
          " * the rule in use")
    flat = sum(1 for _, t, _ in rows if t in ("translation", "similarity", "affine"))
    print(f"  {'factor':>6s} {'margin':>6s}  flat sets missed/underfit of {flat}   others given a planar model "
          f"of {len(rows) - flat}   looser")
    for f, m in CANDIDATES:
        verdicts = [judge(planar_choice(fits, f, m)[0], t) for _, t, fits in rows]
        mark = "*" if (f, m) == (PLANAR_FACTOR, PLANAR_MARGIN_PX) else " "
        print(f" {mark}{f:6.2f} {m:6.2f}  {verdicts.count('missed'):3d} / {verdicts.count('underfit'):<3d}"
              f"{'':27s}{verdicts.count('false'):3d}{'':31s}{verdicts.count('looser'):3d}")
    return 0
