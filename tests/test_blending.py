"""The feather blender alone: fed pixels already warped, with weights and origins (prepare → feed →
blend), it returns their weighted average in the output dtype."""

from __future__ import annotations

import numpy as np

from stitcher.compositing.blending import FeatherBlender


def test_weighted_average_of_regions_fed_at_their_origins():
    bl = FeatherBlender(3, np.float32, 1.0)
    bl.prepare((10, 20, 30, 35))  # a 20 x 15 region of the canvas, top-left at column 10, row 20
    a = np.full((5, 8, 3), 0.2, np.float32)
    b = np.full((15, 6), 0.8, np.float32)  # grey: the same value in every channel
    bl.feed(a, np.full((5, 8), 3.0, np.float32), (12, 22))
    bl.feed(b, np.full((15, 6), 1.0, np.float32), (16, 20), gain=0.5)
    out, mask = bl.blend()
    assert out.shape == (15, 20, 3) and out.dtype == np.float32
    # a covers columns 12..19, rows 22..26; b columns 16..21, all rows
    assert np.allclose(out[2, 2], 0.2) and np.allclose(out[10, 8], 0.4)  # only a; only b (0.8 x gain 0.5)
    both = (3.0 * 0.2 + 1.0 * 0.4) / 4.0
    assert np.allclose(out[2, 7], both)
    assert not mask[0, 0] and mask[2, 2] and mask[10, 8]
    assert mask.sum() == 5 * 8 + 15 * 6 - 5 * 4


def test_integer_output_is_rounded_and_clipped_and_alpha_marks_coverage():
    bl = FeatherBlender(1, np.uint8, 255.0, alpha=True)
    bl.prepare((0, 0, 4, 2))
    bl.feed(np.array([[100, 300], [10, 0]], np.float32), np.array([[1, 1], [0.5, 0]], np.float32), (1, 0))
    out = np.full((2, 4, 2), 7, np.uint8)
    mask = np.zeros((2, 4), bool)
    res, m = bl.blend(out, mask)  # written into the given arrays
    assert res is out and m is mask
    assert out[0, :, 0].tolist() == [0, 100, 255, 0] and out[1, 1, 0] == 10
    assert out[..., 1].tolist() == [[0, 255, 255, 0], [0, 255, 0, 0]]
    assert mask.tolist() == [[False, True, True, False], [False, True, False, False]]


def test_zero_weight_contributes_nothing():
    bl = FeatherBlender(3, np.uint16, 65535.0)
    bl.prepare((0, 0, 3, 1))
    bl.feed(np.full((1, 3, 3), 60000, np.uint16), np.array([[0, 1, 1]], np.float32), (0, 0))
    bl.feed(np.full((1, 3, 3), 1000, np.uint16), np.array([[1, 1, 0]], np.float32), (0, 0))
    out, mask = bl.blend()
    assert out[0, :, 0].tolist() == [1000, 30500, 60000] and mask.all()


def test_multiband_seam_at_an_image_edge_makes_no_step():
    """B (brighter) starts 2 px left of the seam: filled beyond its own pixels, its pyramid does
    not carry its drop to black across the seam, so the blend stays between A and B (monotonic);
    built over black, it overshoots on both sides (what parrington's grass showed)."""
    from stitcher.compositing.blending import MultiBandBlender

    H, W = 64, 256
    a = np.full((H, W, 3), 100, np.uint8)
    b = np.zeros((H, W, 3), np.uint8)
    b[:, 126:] = 120
    own = np.zeros((H, W), bool)
    own[:, 126:] = True
    seam = np.zeros((H, W), np.float32)
    seam[:, 128:] = 1

    def run(filled: bool) -> np.ndarray:
        bl = MultiBandBlender(3, np.uint8)
        bl.prepare((0, 0, W, H))
        bl.feed(a, 1 - seam, (0, 0), 1.0, support=np.ones((H, W), bool) if filled else None)
        bl.feed(b, seam, (0, 0), 1.0, support=own if filled else None)
        out, _ = bl.blend()
        return out[H // 2, :, 0].astype(int)

    row = run(True)
    assert row.min() >= 99 and row.max() <= 121, row
    assert (np.diff(row) >= -1).all(), "monotonic from A to B"
    assert row[:64].max() <= 101 and row[-64:].min() >= 119
    old = run(False)
    assert old.min() < 95 or old.max() > 125, "over black the edge leaks across the seam"
