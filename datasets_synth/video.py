"""A panning video with known camera rotation per frame: a camera turning about its centre over the
synthetic world (:func:`datasets_synth.render.scene_world`), with motion blur, noise, a pause, a
shaky stretch and some frames blurred by a jerk of the hand.  Written with PyAV (H.264); the truth
(K, R, yaw and blur of every frame) goes to ``<video>.json``."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from .render import rotation, scene_world

__all__ = ["VideoSpec", "render_video"]


@dataclass(frozen=True)
class VideoSpec:
    """``seconds`` of video at ``fps``, ``size`` (w, h), ``focal`` px; the camera turns ``sweep_deg``
    of yaw at a constant speed, except during ``pause`` (start, end seconds: it stands still) and
    with small random pitch and roll (``shake_deg``) during ``shaky`` (start, end seconds).  Every
    frame has the motion blur of ``exposure`` (fraction of a frame's time); the frames in
    ``jerks`` (start, end seconds) and a random ``jerk_share`` of the others are blurred by
    ``jerk_px`` more (a jerk of the hand).  ``rotation_tag`` writes a display rotation
    (degrees, counter-clockwise, as FFmpeg's display matrix) without turning the pixels."""

    seconds: float = 5.0
    fps: int = 30
    size: tuple[int, int] = (480, 270)
    focal: float = 380.0
    sweep_deg: float = 150.0
    pause: tuple[float, float] = (1.0, 1.6)
    shaky: tuple[float, float] = (3.0, 3.8)
    shake_deg: float = 0.6
    exposure: float = 0.5
    jerks: tuple[float, float] = (2.2, 2.4)
    jerk_share: float = 0.08
    jerk_px: float = 14.0
    noise: float = 2.0
    seed: int = 0
    rotation_tag: int = 0
    crf: int = 18


def _poses(spec: VideoSpec, rng) -> list[tuple[float, float, float]]:
    n = int(round(spec.seconds * spec.fps))
    t = np.arange(n) / spec.fps
    moving = ~((t >= spec.pause[0]) & (t < spec.pause[1]))
    speed = spec.sweep_deg / max(1, moving.sum() - 1)
    yaw = np.concatenate([[0.0], np.cumsum(moving[1:] * speed)]) - spec.sweep_deg / 2
    shaky = (t >= spec.shaky[0]) & (t < spec.shaky[1])
    pitch = np.where(shaky, rng.uniform(-spec.shake_deg, spec.shake_deg, n), 0.0)
    roll = np.where(shaky, rng.uniform(-spec.shake_deg, spec.shake_deg, n), 0.0)
    return [(float(a), float(b), float(c)) for a, b, c in zip(yaw, pitch, roll)]


def _blur(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Motion blur along (dx, dy) pixels: the frame averaged along that line."""
    length = float(np.hypot(dx, dy))
    if length < 1.0:
        return img
    k = int(np.ceil(length)) | 1
    kernel = np.zeros((k, k), np.float32)
    c = k // 2
    cv2.line(kernel, (int(round(c - dx / 2)), int(round(c - dy / 2))), (int(round(c + dx / 2)), int(round(c + dy / 2))),
             1.0, 1, cv2.LINE_AA)
    return cv2.filter2D(img, -1, kernel / kernel.sum())


def render_video(path: str | Path, spec: VideoSpec = VideoSpec()) -> dict:
    """Render and encode the video to ``path`` (.mp4, .mkv, ...); returns (and writes) its truth."""
    import av

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(spec.seed)
    w, h = spec.size
    if w % 2 or h % 2:
        raise ValueError(f"size {w}x{h}: H.264 (4:2:0) needs an even width and height")
    K = np.array([[spec.focal, 0, (w - 1) / 2], [0, spec.focal, (h - 1) / 2], [0, 0, 1.0]])
    poses = _poses(spec, rng)
    ppr = 1.25 * spec.focal
    half_v = np.arctan2(h / 2, spec.focal) + np.radians(spec.shake_deg) + 0.1
    lat0 = -half_v
    tw, th = int(np.ceil(2 * np.pi * ppr)), int(np.ceil(2 * half_v * ppr)) + 2
    scene = {"width": tw, "height": th, "seed": spec.seed, "tile": max(64, int(ppr * 0.3)), "ppr": ppr, "lat0": lat0,
             "repeat": 0, "pattern": ""}
    world = scene_world(scene)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    base = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs)], -1).reshape(-1, 3)
    n = len(poses)
    jerky = [spec.jerks[0] <= k / spec.fps < spec.jerks[1] or rng.random() < spec.jerk_share for k in range(n)]
    frames = []
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=spec.fps)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.options = {"crf": str(spec.crf), "preset": "veryfast"}
        if spec.rotation_tag:
            stream.set_display_rotation(spec.rotation_tag)
        for k, (yaw, pitch, roll) in enumerate(poses):
            R = rotation(yaw, pitch, roll)
            d = base @ R
            lon = np.arctan2(d[:, 0], d[:, 2]).reshape(h, w)
            lat = np.arctan2(d[:, 1], np.hypot(d[:, 0], d[:, 2])).reshape(h, w)
            img = cv2.remap(world, ((lon + np.pi) * ppr).astype(np.float32), ((lat - lat0) * ppr).astype(np.float32),
                            cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            k0, k1 = max(k - 1, 0), min(k + 1, n - 1)
            speed = (poses[k1][0] - poses[k0][0]) / max(1, k1 - k0)  # degrees a frame, around this one
            dx = np.radians(speed) * spec.focal * spec.exposure
            blur = abs(dx) + (spec.jerk_px if jerky[k] else 0.0)
            img = _blur(img, np.sign(dx or 1.0) * blur, 0.0)
            img = np.clip(img.astype(np.float32) + rng.normal(0, spec.noise, img.shape), 0, 255).astype(np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")):
                container.mux(packet)
            frames.append({"frame": k, "time_s": k / spec.fps, "yaw_deg": yaw, "pitch_deg": pitch, "roll_deg": roll,
                           "R": R.tolist(), "blur_px": float(blur), "jerk": bool(jerky[k])})
        for packet in stream.encode():
            container.mux(packet)
    truth = {"kind": "video", "spec": asdict(spec), "K": K.tolist(), "size": [w, h], "fps": spec.fps,
             "frames": frames, "world": scene}
    Path(str(path) + ".json").write_text(json.dumps(truth))
    return truth
