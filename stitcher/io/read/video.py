"""Video input: the keyframes of a panning video, chosen in one streamed pass.

A video file stands wherever images are accepted.  Its frames are decoded one at a time (PyAV,
FFmpeg inside), so memory holds the keyframes and a few frames, whatever the video's length.  The
motion between consecutive frames is measured at low resolution by phase correlation; a new
keyframe is due when its view overlaps the last keyframe's by less than ``frame_overlap``, and of the
frames near that point (overlap within ±0.1 of it) the sharpest (variance of the Laplacian) is
taken, so a frame blurred by a fast turn is passed over for a sharp neighbour.  Frames that hardly
move (a pause) never become due.  Each keyframe is a :class:`FrameRef`: the video's path, the
frame's index and time, its sharpness, and its pixels.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from ...errors import InputError
from .suffixes import VIDEO_SUFFIXES

__all__ = ["VIDEO_SUFFIXES", "is_video", "FrameRef", "VideoSummary", "select_keyframes", "between", "read_frame",
           "frame_entry", "frame_refs", "with_pixels", "expand_videos"]


#: Width of the grey frames motion and sharpness are measured on.
MOTION_WIDTH = 320
#: Frame-to-frame motion below this (pixels of the motion frames) counts as standing still.
STILL_PX = 0.1
#: The frames whose overlap with the last keyframe is within this of the target are candidates.
WINDOW = 0.1
#: The first keyframe is the sharpest of the frames that overlap the first frame by at least this.
FIRST_WINDOW = 0.9
#: At the end, the sharpest frame beyond this overlap with the last keyframe closes the sweep.
TAIL_OVERLAP = 0.85


def is_video(item: object) -> bool:
    """A path whose suffix is a video container's."""
    return isinstance(item, (str, os.PathLike)) and Path(item).suffix.lower() in VIDEO_SUFFIXES


@dataclass(frozen=True)
class FrameRef:
    """One frame of a video, as an input image: ``path``, ``frame`` (its index in decoding order),
    ``time_s`` (its presentation time), ``sharpness`` (variance of the Laplacian of its motion
    frame; None when not measured), ``track`` (where the video's motion track puts this frame's
    content relative to the first frame's, (x, y) full-resolution pixels: a point of the scene
    shown at ``x`` in the first frame is shown near ``x + track`` here; None when not measured) and,
    when already decoded, ``pixels`` (H, W, 3) uint8 RGB with the video's rotation applied.
    Without pixels, :func:`read_frame` decodes it again."""

    path: Path
    frame: int
    time_s: float
    sharpness: float | None = None
    pixels: np.ndarray | None = field(default=None, repr=False, compare=False)
    track: tuple[float, float] | None = None

    @property
    def name(self) -> str:
        return f"{self.path.name}#{self.frame}"


@dataclass(frozen=True)
class VideoSummary:
    """What :func:`select_keyframes` did with one video: frames decoded, keyframes chosen (their
    indices), frames skipped by reason (``still``: hardly moved since the previous frame;
    ``between``: well inside the last keyframe's view; ``less_sharp``: a sharper frame near the same
    point was chosen; ``thinned``: dropped to keep ``max_frames``; ``stepped``: between the frames
    ``frame_step`` takes), the frame rate, the rotation applied, and a note (a damaged tail).
    ``track`` (frames, 2), ``sharpness`` and ``times`` (frames,) are every frame's motion-track
    position (full-resolution pixels, see :class:`FrameRef`), sharpness and time, for choosing
    frames between keyframes later (:func:`between`); ``added`` lists the frames taken between keyframes that did
    not match, with why (see :func:`stitcher.run.pipeline.stitch`)."""

    path: str
    frames: int
    keyframes: tuple[int, ...]
    skipped: dict
    fps: float | None
    rotation: int
    note: str | None = None
    track: np.ndarray | None = field(default=None, repr=False, compare=False)
    sharpness: np.ndarray | None = field(default=None, repr=False, compare=False)
    times: np.ndarray | None = field(default=None, repr=False, compare=False)
    added: tuple = ()

    def to_json(self) -> dict:
        return {"path": self.path, "frames": self.frames, "keyframes": list(self.keyframes),
                "skipped": dict(self.skipped), "fps": self.fps, "rotation": self.rotation, "note": self.note,
                "added": [dict(a) for a in self.added]}


def _open(path: Path):
    import av

    if not path.is_file():
        raise InputError(f"video {path}: no such file")
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError, ValueError) as exc:
        raise InputError(f"video {path.name}: cannot be decoded ({exc})") from None
    if not container.streams.video:
        what = "an audio-only file" if container.streams.audio else "no stream of pictures"
        container.close()
        raise InputError(f"video {path.name}: has no video stream ({what}); give a video with pictures")
    stream = container.streams.video[0]
    stream.thread_type = "AUTO"  # FFmpeg decodes on all cores
    return container, stream


def _frames(container, stream, notes: list):
    """The decoded frames; a damaged tail ends them, with a note, keeping the frames before it."""
    import av

    n = 0
    try:
        for frame in container.decode(stream):
            n += 1
            yield frame
    except (av.FFmpegError, OSError) as exc:
        if n == 0:
            raise InputError(f"video {Path(container.name).name}: cannot be decoded ({exc})") from None
        notes.append(f"decoding stopped after frame {n - 1} ({exc.__class__.__name__}); the frames before it are used")


def _quarter_turns(frame, name: str) -> int:
    """The display rotation of a frame in counter-clockwise quarter turns."""
    rot = int(round(getattr(frame, "rotation", 0) or 0))
    if rot % 90:
        raise InputError(f"video {name}: its rotation tag says {rot}°, not a quarter turn; "
                         "re-encode it upright (e.g. ffmpeg -i IN -vf transpose OUT)")
    return (rot // 90) % 4


def _rgb(frame, turns: int) -> np.ndarray:
    a = frame.to_ndarray(format="rgb24")
    return np.ascontiguousarray(np.rot90(a, turns)) if turns else a


def _motion_frame(frame, turns: int) -> np.ndarray:
    w, h = frame.width, frame.height
    s = min(1.0, MOTION_WIDTH / max(w, h))
    small = frame.reformat(width=max(16, round(w * s)) // 2 * 2, height=max(16, round(h * s)) // 2 * 2,
                           format="gray").to_ndarray()
    small = np.rot90(small, turns) if turns else small
    return np.ascontiguousarray(small, dtype=np.float32)


def _sharpness(g: np.ndarray) -> float:
    return float(cv2.Laplacian(g, cv2.CV_32F, ksize=3).var())


def _overlap(d: np.ndarray, shape: tuple[int, int]) -> float:
    """Overlap of two views of size ``shape`` (h, w) displaced by ``d`` (x, y) pixels."""
    h, w = shape
    return max(0.0, 1.0 - abs(d[0]) / w) * max(0.0, 1.0 - abs(d[1]) / h)


def select_keyframes(path: str | os.PathLike, overlap: float = 0.6, step: int = 0, max_frames: int = 0
                     ) -> tuple[list[FrameRef], VideoSummary]:
    """The keyframes of a video, in one pass over its frames.

    Parameters
    ----------
    overlap : float
        Target overlap of consecutive keyframes (fraction of the frame, 0.3–0.9).
    step : int
        When > 0, every ``step``-th frame instead of motion-based selection.
    max_frames : int
        When > 0, at most this many keyframes (evenly thinned, keeping the first and the last).

    Raises
    ------
    InputError
        The file cannot be decoded, has no video stream or no frames, has a rotation tag that is not
        a quarter turn, or never pans (one keyframe covers everything it shows).
    """
    p = Path(path)
    container, stream = _open(p)
    notes: list[str] = []
    fps = float(stream.average_rate) if stream.average_rate else None
    keys: list[FrameRef] = []
    skipped = {"still": 0, "between": 0, "less_sharp": 0, "thinned": 0, "stepped": 0}
    turns = 0
    n = 0
    track: list[np.ndarray] = []
    sharp: list[float] = []
    times: list[float] = []
    try:
        pos = np.zeros(2)  # the current frame's content offset from frame 0 (motion-frame pixels)
        prev = window = None
        kf_pos = np.zeros(2)
        lo, hi = FIRST_WINDOW, 1.01  # the candidates' overlap with the last keyframe (first: frame 0)
        # best: (sharpness, FrameRef, position, its skip reason if passed over); tail: (sharpness, FrameRef, reason)
        best = tail = None
        for index, frame in enumerate(_frames(container, stream, notes)):
            n = index + 1
            if index == 0:
                turns = _quarter_turns(frame, p.name)
            t = float(frame.time) if frame.time is not None else (index / fps if fps else float(index))
            g = _motion_frame(frame, turns)
            still = False
            if prev is not None:
                if window is None:
                    window = cv2.createHanningWindow((g.shape[1], g.shape[0]), cv2.CV_32F)
                # copies: OpenCV multiplies its inputs by the window in place
                (dx, dy), _ = cv2.phaseCorrelate(prev.copy(), g.copy(), window)
                pos = pos + (dx, dy)
                still = abs(dx) + abs(dy) < STILL_PX
            prev = g
            s = _sharpness(g)
            track.append(pos.copy())
            sharp.append(s)
            times.append(t)
            if step > 0:
                if index % step == 0:
                    keys.append(FrameRef(p, index, t, s, _rgb(frame, turns)))
                else:
                    skipped["stepped"] += 1
                continue
            while True:
                ov = _overlap(pos - kf_pos, g.shape)
                if ov >= lo and ov <= hi:  # a candidate for the next keyframe
                    passed = "still" if still else "less_sharp"  # why, if it is not the one taken
                    if best is None or s > best[0]:
                        if best is not None:
                            skipped[best[3]] += 1
                        best = (s, FrameRef(p, index, t, s, _rgb(frame, turns)), pos.copy(), passed)
                    else:
                        skipped[passed] += 1
                    break
                if ov > hi:
                    reason = "still" if still else "between"
                    skipped[reason] += 1
                    if ov < TAIL_OVERLAP:
                        if tail is None or s > tail[0]:
                            tail = (s, FrameRef(p, index, t, s, _rgb(frame, turns)), reason)
                    break
                # beyond the window: the best candidate becomes the keyframe (or, after a jump past
                # the whole window, this frame), and this frame is judged again against it
                jumped = best is None
                if jumped:
                    best = (s, FrameRef(p, index, t, s, _rgb(frame, turns)), pos.copy(), "")
                keys.append(best[1])
                kf_pos, best, tail = best[2], None, None
                lo, hi = overlap - WINDOW, overlap + WINDOW
                if jumped:
                    break
        if best is not None:
            keys.append(best[1])  # the sweep ended near a keyframe's point
        elif tail is not None:  # it ended short of one: its sharpest frame that shows new ground
            keys.append(tail[1])
            skipped[tail[2]] -= 1
        motion_width = g.shape[1] if n else 1
    finally:
        container.close()
    if n == 0:
        raise InputError(f"video {p.name}: has no frames")
    if max_frames and len(keys) > max_frames:
        keep = sorted(set(np.round(np.linspace(0, len(keys) - 1, max_frames)).astype(int).tolist()))
        skipped["thinned"] = len(keys) - len(keep)
        keys = [keys[k] for k in keep]
    if len(keys) < 2:
        raise InputError(f"video {p.name}: never pans — its {n} frames all show about the same view; "
                         "film a slow turn that sweeps across the scene (or lower --frame-overlap)")
    # the track in full-resolution pixels (the motion frames are the frames, shrunk)
    full = np.asarray(track) * (keys[0].pixels.shape[1] / motion_width)
    keys = [replace(k, track=(float(full[k.frame][0]), float(full[k.frame][1]))) for k in keys]
    summary = VideoSummary(str(p), n, tuple(k.frame for k in keys), {k: v for k, v in skipped.items() if v},
                           fps, turns * 90, "; ".join(notes) or None, full, np.asarray(sharp), np.asarray(times))
    return keys, summary


#: Frames between two keyframes are taken from this share of their interval around its middle.
BETWEEN_WINDOW = 0.3


def between(summary: VideoSummary, a: int, b: int) -> FrameRef | None:
    """A frame to take between frames ``a`` and ``b`` of a video (``a < b``), without its pixels:
    of the frames whose track position lies in the middle ``BETWEEN_WINDOW`` of the way from
    ``a``'s to ``b``'s, the sharpest; None when no frame lies between them (``b = a + 1``: the
    video cuts there, or its frames do not match)."""
    if b - a < 2 or summary.track is None:
        return None
    inner = np.arange(a + 1, b)
    way = summary.track[b] - summary.track[a]
    length = float(np.hypot(*way))
    # how far along the way from a to b each frame's view is (0 at a, 1 at b)
    t = ((summary.track[inner] - summary.track[a]) @ way) / (length * length) if length > 1e-9 else \
        (inner - a) / float(b - a)
    near = inner[np.abs(t - 0.5) <= BETWEEN_WINDOW / 2]
    if not len(near):  # the track jumps over the middle: the frame nearest it
        near = inner[[int(np.argmin(np.abs(t - 0.5)))]]
    k = int(near[np.argmax(summary.sharpness[near])])
    return FrameRef(Path(summary.path), k, float(summary.times[k]), float(summary.sharpness[k]),
                    track=(float(summary.track[k][0]), float(summary.track[k][1])))


def read_frame(ref: FrameRef) -> np.ndarray:
    """The pixels of one frame of a video (decoding it again from the start: frames are counted in
    decoding order, which seeking cannot promise to keep)."""
    pixels = with_pixels([ref], [0])[0].pixels
    if pixels is None:
        raise InputError(f"video {Path(ref.path).name}: has no frame {ref.frame}")
    return pixels


def frame_entry(item) -> dict | None:
    """``{"frame", "time_s", "sharpness"}`` of a video's keyframe (a :class:`FrameRef`, or an image
    read from one), None for anything else: what the report and :class:`Panorama` keep of it."""
    if getattr(item, "frame", None) is None:
        return None
    return {"frame": item.frame, "time_s": item.time_s, "sharpness": item.sharpness}


def frame_refs(paths, frames) -> list:
    """The inputs a panorama's images stand for (its ``paths`` and ``frames``): a video's keyframe as
    a :class:`FrameRef` (to decode again), any other image as its path."""
    return [p if f is None else FrameRef(Path(p), f["frame"], f["time_s"], f["sharpness"]) for p, f in zip(paths, frames)]


def with_pixels(items: list, wanted) -> list:
    """``items`` with the :class:`FrameRef` at the positions ``wanted`` decoded, one pass per video."""
    need: dict[Path, dict[int, list[int]]] = {}
    for k in wanted:
        if 0 <= k < len(items) and isinstance(items[k], FrameRef) and items[k].pixels is None:
            need.setdefault(Path(items[k].path), {}).setdefault(items[k].frame, []).append(k)
    out = list(items)
    for path, frames in need.items():
        container, stream = _open(path)
        try:
            turns, last = None, max(frames)
            for index, frame in enumerate(_frames(container, stream, [])):
                if turns is None:
                    turns = _quarter_turns(frame, path.name)
                if index in frames:
                    pixels = _rgb(frame, turns)
                    for k in frames[index]:
                        out[k] = replace(out[k], frame=index, pixels=pixels)
                if index >= last:
                    break
        finally:
            container.close()
    return out


def expand_videos(items, overlap: float = 0.6, step: int = 0, max_frames: int = 0
                  ) -> tuple[list, tuple[VideoSummary, ...]]:
    """``items`` with every video path replaced by its keyframes (:class:`FrameRef`), in place;
    and what was done with each video.  Other items pass through."""
    if isinstance(items, (str, os.PathLike, np.ndarray)):
        return items, ()
    out, summaries = [], []
    for item in items:
        if is_video(item):
            keys, summary = select_keyframes(item, overlap, step, max_frames)
            out.extend(keys)
            summaries.append(summary)
        else:
            out.append(item)
    return out, tuple(summaries)
