"""Stitching files to files: :func:`stitch_to_files`, the ``stitch`` command's and a batch job's run
(:func:`~stitcher.run.pipeline.stitch`, then every other panorama found composed, and the report)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..config import StitchConfig
from ..io import check_output, write_json
from ..io.read.video import frame_refs
from ..report import report
from ..types import Panorama
from .masking import mask_files
from .parallel import Progress
from .pipeline import compose, stitch

__all__ = ["stitch_to_files", "Written"]


@dataclass(frozen=True)
class Written:
    """What :func:`stitch_to_files` wrote: the main panorama, every panorama with its file (the
    main one first), and the report (a dict) when one was written."""

    panorama: Panorama
    outputs: tuple
    report: dict | None


def stitch_to_files(
    files: Sequence[Path],
    out: Path,
    config: StitchConfig | None = None,
    *,
    report_path: Path | None = None,
    masks: Sequence[object | None] | None = None,
    largest_only: bool = False,
    progress: Progress | None = None,
    keep_report: bool = False,
    client: object | None = None,
    positions: Mapping[str, tuple[float, float]] | None = None,
    keep: Sequence[object | None] | None = None,
    remove: Sequence[object | None] | None = None,
    compose_masks: Sequence[object | None] | None = None,
) -> Written:
    """Stitch ``files`` and write every panorama found: the largest to ``out``, the others to
    ``out_2``, ``out_3``, … (unless ``largest_only``), and the report to ``report_path``
    (``keep_report``: the report is made, and returned, without a path too).

    Every file is written atomically; inputs (and masks) are never written over.  ``client``:
    a Dask cluster to composite on; ``keep``, ``remove``, ``compose_masks``: compositing masks
    (see :func:`~stitcher.run.pipeline.stitch`).
    """
    cfg = config or StitchConfig()
    out = Path(out)
    protect = tuple(Path(f) for f in files) + mask_files(masks, keep, remove, compose_masks)
    shown = {"keep": keep, "remove": remove, "compose_masks": compose_masks}
    check_output(out, protect, cfg.alpha)
    pano = stitch(files, cfg, masks=masks, progress=progress, output=out, protect=protect, client=client,
                  positions=positions, **shown)
    if pano.frames:  # the images a video stood for, as compose needs them
        files = frame_refs(pano.paths, pano.frames)
    written = [(out, pano)]
    outputs: list[str | None] = [str(out)]
    for n, alignment in enumerate(pano.panoramas[1:], 2):
        if largest_only or len(alignment.members) < 2:
            outputs.append(None)
            continue
        extra = out.with_name(f"{out.stem}_{n}{out.suffix}")
        other = compose(files, alignment, cfg, output=extra, protect=protect, client=client, **shown)
        outputs.append(str(extra))
        written.append((extra, other))
    rep = None
    if report_path is not None or keep_report:
        rep = report(pano, str(out), files, outputs, masks=shown)
    if report_path is not None:
        write_json(report_path, rep, protect=protect + tuple(p for p, _ in written))
    return Written(pano, tuple(written), rep)
