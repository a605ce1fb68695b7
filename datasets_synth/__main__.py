"""``python -m datasets_synth rotating|planar|courtyard|handheld|gigapan|brackets|people --out DIR ...``: write a synthetic set + truth.json."""

from __future__ import annotations

import argparse
import sys

from .brackets import BracketSpec, render_brackets
from .people import PeopleSpec, render_people
from .documents import PlanarSpec, render_planar
from .gigapan import GigapanSpec, render_gigapan
from .render import CourtyardSpec, HandheldSpec, RotatingSpec, render_courtyard, render_handheld, render_rotating
from .video import VideoSpec, render_video


def _size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m datasets_synth", description=__doc__)
    sub = p.add_subparsers(dest="kind", required=True)
    r = sub.add_parser("rotating", help="camera rotating about its centre: H = K R K^-1")
    r.add_argument("--out", required=True)
    r.add_argument("--views", type=int, default=RotatingSpec.views)
    r.add_argument("--step-deg", type=float, default=RotatingSpec.step_deg, help="yaw between neighbours")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--size", type=_size, default=RotatingSpec.size, help="WxH, e.g. 640x480")
    r.add_argument("--focal", type=float, default=RotatingSpec.focal, help="focal length, pixels")
    r.add_argument("--noise", type=float, default=RotatingSpec.noise, help="sensor noise sigma (0-255 scale)")
    r.add_argument("--gain", type=float, nargs=2, default=RotatingSpec.gain_range, metavar=("LO", "HI"), help="per-view gain range")
    r.add_argument("--jitter-deg", type=float, default=RotatingSpec.jitter_deg, help="random pitch/roll per view")
    r.add_argument("--k1", type=float, default=0.0, help="radial distortion: n (1 + k1 r² + k2 r⁴), focal-normalised")
    r.add_argument("--k2", type=float, default=0.0, help="radial distortion")
    r.add_argument("--vignetting", type=float, default=0.0, help="corner darkening, 0..1")
    r.add_argument("--distractor", action="store_true", help="add an image that belongs to no panorama")
    r.add_argument("--full-turn", action="store_true", help="the views of a row make a full 360° turn")
    r.add_argument("--rows", type=int, default=RotatingSpec.rows, help="rows of views")
    r.add_argument("--row-pitch", type=float, default=RotatingSpec.row_pitch_deg, help="pitch between rows, degrees")
    r.add_argument("--zoom", type=float, default=RotatingSpec.zoom, help="each view's focal within ±this fraction")
    r.add_argument("--tilt", type=float, default=RotatingSpec.tilt_deg, help="pitch of every view, degrees (+: down)")
    r.add_argument("--moving-object", action="store_true", help="paste an object into one view only (it moved)")
    r.add_argument("--repeat", type=int, default=0, metavar="N",
                   help="show each of three large pictures N times around the turn (some mirrored)")
    r.add_argument("--pattern", choices=("floor", "facades"), default="",
                   help="a tiled floor below the horizon, or a row of identical façades along it")
    r.add_argument("--texture", choices=("foliage", "water", "lowtex"), default="",
                   help="the world instead of the photo mosaic: leaves that all look alike, water under a bare sky "
                        "(a shore band between), or smooth walls with few marks")
    r.add_argument("--wind", type=float, default=0.0, metavar="PX",
                   help="move the scene non-rigidly by about this many pixels between views (leaves in the wind)")
    r.add_argument("--blur", type=float, default=0.0, metavar="PX", help="horizontal motion blur of every view")
    r.add_argument("--pitch-ramp", type=float, default=0.0, metavar="DEG",
                   help="tilt the last third of the views down by up to this many degrees")
    q = sub.add_parser("planar", help="views of a flat document: at a slant (homographies), or from straight "
                                      "above (--slant 0: translations; with --turn or --zoom, similarities)")
    q.add_argument("--out", required=True)
    q.add_argument("--views", type=int, default=PlanarSpec.views)
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--size", type=_size, default=PlanarSpec.size)
    q.add_argument("--overlap", type=float, default=PlanarSpec.overlap)
    q.add_argument("--noise", type=float, default=PlanarSpec.noise)
    q.add_argument("--distractor", action="store_true")
    q.add_argument("--rows", type=int, default=PlanarSpec.rows)
    q.add_argument("--slant", type=float, default=PlanarSpec.slant,
                   help="corners moved by up to this share of the view's size (0: the camera straight above)")
    q.add_argument("--turn", type=float, default=PlanarSpec.turn_deg, metavar="DEG")
    q.add_argument("--zoom", type=float, default=PlanarSpec.zoom, help="each view scaled by 1 ± up to this")
    c = sub.add_parser("courtyard", help="a hand-held turn in a courtyard: the camera off the turning axis (parallax)")
    c.add_argument("--out", required=True)
    c.add_argument("--views", type=int, default=CourtyardSpec.views, help="views around a full turn")
    c.add_argument("--size", type=_size, default=CourtyardSpec.size, help="WxH, e.g. 720x480")
    c.add_argument("--focal", type=float, default=CourtyardSpec.focal, help="focal length, pixels")
    c.add_argument("--offset", type=float, default=CourtyardSpec.offset,
                   help="metres the camera is held in front of the turning axis")
    c.add_argument("--wobble", type=float, default=CourtyardSpec.wobble, help="random shift of the camera, metres")
    c.add_argument("--radius", type=float, default=CourtyardSpec.radius, help="metres to the courtyard's walls")
    c.add_argument("--depth", action="store_true", help="write each view's depth map beside it")
    c.add_argument("--true-views", action="store_true",
                   help="write the true panorama in each view's frame (the scene from the views' mean centre) to true/")
    c.add_argument("--seed", type=int, default=0)
    hh = sub.add_parser("handheld", help="a hand-held walk-and-turn: the camera moves between shots (parallax, with "
                                         "depth maps: every pixel's true correspondence is known)")
    hh.add_argument("--out", required=True)
    hh.add_argument("--views", type=int, default=HandheldSpec.views)
    hh.add_argument("--step-deg", type=float, default=HandheldSpec.step_deg, help="yaw between views")
    hh.add_argument("--walk", type=float, default=HandheldSpec.walk, help="metres the camera moves between views")
    hh.add_argument("--size", type=_size, default=HandheldSpec.size, help="WxH, e.g. 640x480")
    hh.add_argument("--focal", type=float, default=HandheldSpec.focal, help="focal length, pixels")
    hh.add_argument("--true-views", action="store_true",
                    help="write the true panorama in each view's frame (the scene from the views' mean centre) to true/")
    hh.add_argument("--seed", type=int, default=0)
    g = sub.add_parser("gigapan", help="rows x columns of a long lens on a robotic head, files in serpentine order")
    g.add_argument("--out", required=True)
    g.add_argument("--rows", type=int, default=GigapanSpec.rows)
    g.add_argument("--cols", type=int, default=GigapanSpec.cols)
    g.add_argument("--size", type=_size, default=GigapanSpec.size, help="WxH, e.g. 640x480")
    g.add_argument("--focal", type=float, default=GigapanSpec.focal, help="focal length, pixels")
    g.add_argument("--overlap", type=float, default=GigapanSpec.overlap, help="share of a frame neighbours overlap by")
    g.add_argument("--missing", type=int, default=0, help="frames the head skipped (at random)")
    g.add_argument("--row-order", action="store_true", help="files row by row, each left to right (not serpentine)")
    g.add_argument("--seed", type=int, default=0)
    b = sub.add_parser("brackets", help="a bracketed turn: every position shot at several exposures (JPEG + EXIF), "
                                        "with the true radiance")
    b.add_argument("--out", required=True)
    b.add_argument("--positions", type=int, default=BracketSpec.positions, help="camera positions in the turn")
    b.add_argument("--step-deg", type=float, default=BracketSpec.step_deg)
    b.add_argument("--rows", type=int, default=BracketSpec.rows)
    b.add_argument("--evs", type=float, nargs="+", default=list(BracketSpec.evs), help="EV offsets of the brackets")
    b.add_argument("--size", type=_size, default=BracketSpec.size, help="WxH, e.g. 640x480")
    b.add_argument("--focal", type=float, default=BracketSpec.focal, help="focal length, pixels")
    b.add_argument("--scene", choices=("interior", "sun"), default=BracketSpec.scene)
    b.add_argument("--curve", choices=("gamma", "filmic"), default=BracketSpec.curve, help="the camera's response")
    b.add_argument("--handheld-deg", type=float, default=0.0, help="each bracket's own rotation jitter (0: a tripod)")
    b.add_argument("--ghost", action="store_true", help="a person-like object in one bracket of the middle stack")
    b.add_argument("--seed", type=int, default=0)
    pe = sub.add_parser("people", help="a rotating set with person-like figures that stand somewhere else in every "
                                       "shot, the empty views and each view's labels beside it")
    pe.add_argument("--out", required=True)
    pe.add_argument("--views", type=int, default=6)
    pe.add_argument("--step-deg", type=float, default=20.0, help="yaw between views")
    pe.add_argument("--people", type=int, default=PeopleSpec.people, help="how many walk through")
    pe.add_argument("--walk-deg", type=float, default=PeopleSpec.step_deg, help="how far a person moves between shots")
    pe.add_argument("--seed", type=int, default=0)
    v = sub.add_parser("video", help="a panning video (30 fps, motion blur, noise, a pause, a shaky stretch)")
    v.add_argument("--out", required=True, help="the video file (.mp4, .mkv, ...); the truth goes to OUT.json")
    v.add_argument("--seconds", type=float, default=VideoSpec.seconds)
    v.add_argument("--fps", type=int, default=VideoSpec.fps)
    v.add_argument("--size", type=_size, default=VideoSpec.size, help="WxH, e.g. 1920x1080")
    v.add_argument("--focal", type=float, default=VideoSpec.focal, help="focal length, pixels")
    v.add_argument("--sweep-deg", type=float, default=VideoSpec.sweep_deg, help="yaw the pan turns through")
    v.add_argument("--rotation-tag", type=int, default=0, help="display rotation to write (degrees, counter-clockwise)")
    v.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    if a.kind == "video":
        truth = render_video(a.out, VideoSpec(seconds=a.seconds, fps=a.fps, size=a.size, focal=a.focal,
                                              sweep_deg=a.sweep_deg, rotation_tag=a.rotation_tag, seed=a.seed))
        print(f"wrote {len(truth['frames'])} frames to {a.out} and its truth to {a.out}.json")
        return 0
    if a.kind == "rotating":
        spec = RotatingSpec(views=a.views, step_deg=a.step_deg, size=a.size, focal=a.focal, noise=a.noise,
                            gain_range=tuple(a.gain), jitter_deg=a.jitter_deg, k1=a.k1, k2=a.k2,
                            vignetting=a.vignetting, distractor=a.distractor, seed=a.seed, full_turn=a.full_turn,
                            rows=a.rows, row_pitch_deg=a.row_pitch, zoom=a.zoom, tilt_deg=a.tilt,
                            moving_object=a.moving_object, repeat=a.repeat, pattern=a.pattern, texture=a.texture,
                            wind_px=a.wind, blur_px=a.blur, pitch_ramp_deg=a.pitch_ramp)
        truth = render_rotating(a.out, spec)
    elif a.kind == "brackets":
        truth = render_brackets(a.out, BracketSpec(positions=a.positions, step_deg=a.step_deg, rows=a.rows,
                                                   evs=tuple(a.evs), size=a.size, focal=a.focal, scene=a.scene,
                                                   curve=a.curve, handheld_deg=a.handheld_deg, ghost=a.ghost,
                                                   seed=a.seed))
    elif a.kind == "people":
        rotating = RotatingSpec(views=a.views, step_deg=a.step_deg, seed=a.seed + 3)
        truth = render_people(a.out, PeopleSpec(rotating=rotating, people=a.people, step_deg=a.walk_deg, seed=a.seed))
    elif a.kind == "gigapan":
        truth = render_gigapan(a.out, GigapanSpec(rows=a.rows, cols=a.cols, size=a.size, focal=a.focal,
                                                  overlap=a.overlap, missing=a.missing, serpentine=not a.row_order,
                                                  seed=a.seed))
    elif a.kind == "handheld":
        truth = render_handheld(a.out, HandheldSpec(views=a.views, step_deg=a.step_deg, walk=a.walk, size=a.size,
                                                    focal=a.focal, seed=a.seed, true_views=a.true_views))
    elif a.kind == "courtyard":
        truth = render_courtyard(a.out, CourtyardSpec(views=a.views, size=a.size, focal=a.focal, offset=a.offset,
                                                      wobble=a.wobble, radius=a.radius, seed=a.seed, depth=a.depth,
                                                      true_views=a.true_views))
    else:
        spec = PlanarSpec(views=a.views, size=a.size, overlap=a.overlap, noise=a.noise, distractor=a.distractor,
                          seed=a.seed, rows=a.rows, slant=a.slant, turn_deg=a.turn, zoom=a.zoom)
        truth = render_planar(a.out, spec)
    n = len(truth["images"]) + (1 if "distractor" in truth else 0)
    print(f"wrote {n} images and truth.json to {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
