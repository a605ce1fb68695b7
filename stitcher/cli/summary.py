"""What a finished stitch prints: the one-line summary, the images left out and why, the video
stretches, the notes, and the pixels ``--debug-dir`` draws on."""

from __future__ import annotations

from pathlib import Path


def _summary(pano, out: Path, n_files: int) -> str:
    w, h = pano.size
    kind = pano.projection.name + (", a full turn" if pano.wrap else "")
    if pano.alignment.warp == "local":  # parallax: say so, with the held-out error it removed
        held = pano.alignment.heldout
        kind += (f", local warps: held-out error {held['global']:.1f} -> {held['local']:.1f} px" if held.get("local")
                 else ", local warps")
    line = f"stitched {len(pano.alignment.members)} of {n_files} images into {out} ({w}x{h}, {kind})"
    if pano.stacks:  # bracketed: an image of the panorama is a stack, and every shot counts
        shots = [next((len(st) for st in pano.stacks if name in st), 1) for name in pano.names]
        held = sum(shots[k] for k in pano.alignment.members)
        sizes = "/".join(map(str, sorted({len(st) for st in pano.stacks})))
        mode = "merged to radiance" if "merged to radiance" in (pano.alignment.note or "") else "fused"
        line = (f"stitched {held} of {sum(shots)} shots ({len(pano.stacks)} bracketed stacks of {sizes} exposures, "
                f"{mode}) into {out} ({w}x{h}, {kind})")
    from ..fidelity import overall

    o = overall(pano.fidelity)
    if o is not None and len(pano.fidelity) > 1:  # the photo shown least faithfully: the one to look at first
        line += f"; fidelity {o.mean_ssim:.2f}, least faithful {pano.names[o.worst]} ({o.worst_ssim:.2f})"
    if pano.crop is None and pano.crop_note.startswith("no crop"):  # a crop was asked for and refused
        line += f"; {pano.crop_note}"
    return line


def _finer(pano, scale: float) -> str:
    """A hint when some image has clearly finer pixels than the panorama (mixed resolutions);
    ``scale`` is the --scale the panorama was made with."""
    if not pano.native_scales:
        return ""
    k, s = max(pano.native_scales.items(), key=lambda kv: kv[1])
    if s < 1.25 * pano.scale:
        return ""
    return (f"; note: {pano.names[k]} has {s / pano.scale:.1f}x finer pixels than the panorama "
            f"(--scale {scale * s / pano.scale:.1f} keeps its detail)")


def _left_out(exclusions, names, others_written: bool = False) -> str:
    """Summary of the images left out: each reason in full, except that the many images a flat
    panorama cannot hold are listed by name once (their full reasons are in the report), and that
    images of the other panoramas are not named when those are written too."""
    from ..types import Reason

    wide = sorted(k for k, ex in exclusions.items() if ex.code is Reason.TOO_WIDE)
    rest = [(k, ex) for k, ex in sorted(exclusions.items())
            if k not in wide and not (others_written and ex.code is Reason.SEPARATE)]
    if len(rest) > SUMMARY_REASONS:  # a large set: counts by reason, the first few named
        counts: dict[str, int] = {}
        for _, ex in rest:
            counts[ex.code.value] = counts.get(ex.code.value, 0) + 1
        parts = [f"{len(rest)} images ({', '.join(f'{n} {code}' for code, n in sorted(counts.items()))}; "
                 f"{', '.join(names[k] for k, _ in rest[:3])}, ...: every reason is in the report)"]
    else:
        parts = [ex.message for _, ex in rest]
    if wide:
        which = ", ".join(names[k] for k in wide[:SUMMARY_NAMES]) + (", ..." if len(wide) > SUMMARY_NAMES else "")
        parts.append(f"{len(wide)} too far from the reference for a flat panorama "
                     f"({which}); a rotating-camera projection is needed to include them")
    return "; left out: " + "; ".join(parts) if parts else ""


#: Past this many images left out, the summary line counts them by reason instead of giving each
#: reason (a 1000-frame grid's line stays one line); names listed in one group at most.
SUMMARY_REASONS = 5


SUMMARY_NAMES = 10


def _pixels(pano, files):
    """The images' pixels in the panorama's order (a video's keyframes decoded again)."""
    from ..io import as_image, read_image
    from ..io.read.video import frame_refs, with_pixels

    if pano.frames:
        refs = frame_refs(pano.paths, pano.frames)
        yield from (as_image(r, k).pixels for k, r in enumerate(with_pixels(refs, range(len(refs)))))
        return
    options = pano.config.read_options if pano.config is not None else None
    for k, f in enumerate(files):
        yield (read_image(f, k, options) if options is not None else read_image(f, k)).pixels


def _frames_of(pano, members) -> str:
    """Which stretch of each video a panorama holds (a video that cuts gives several): ``frames
    0-116 of garden.mp4``."""
    spans: dict[str, list[int]] = {}
    for k in members:
        if k < len(pano.frames) and pano.frames[k]:
            spans.setdefault(Path(pano.paths[k]).name, []).append(pano.frames[k]["frame"])
    if len(spans) == 0 or not any(len(v) < len([f for f in pano.frames if f]) for v in spans.values()):
        return ""  # no video, or every keyframe in this panorama
    return " (" + "; ".join(f"frames {min(v)}-{max(v)} of {name}" for name, v in spans.items()) + ")"


def _videos(pano) -> str:
    """What was taken from each video: keyframes of frames, and why the others were skipped."""
    parts = []
    for v in pano.videos:
        why = ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in v.skipped.items())
        added = [a["frame"] for a in v.added if "frame" in a]
        cuts = [a["cut"] for a in v.added if "cut" in a]
        parts.append(f"{Path(v.path).name}: {len(v.keyframes)} keyframes of {v.frames} frames"
                     + (f" (skipped: {why})" if why else "")
                     + (f"; {len(added)} more between keyframes that did not match (frames "
                        f"{', '.join(map(str, sorted(added)))})" if added else "")
                     + (f"; it cuts between frames {', '.join(f'{a} and {b}' for a, b in cuts)}" if cuts else "")
                     + (f"; {v.note}" if v.note else ""))
    return "".join(f"\n  {p}" for p in parts)


def _notes(pano) -> str:
    """What the readers said of the files (a HEIF file holding several images), one per line."""
    return "".join(f"\n  note: {n}" for n in dict.fromkeys(n for n in pano.notes if n))
