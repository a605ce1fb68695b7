"""StitchConfig: every field checks its type, finiteness and range, with a message that says what
is allowed; valid values come out as plain Python numbers."""

from __future__ import annotations

import re

import numpy as np
import pytest

from stitcher import InputError, StitchConfig


@pytest.mark.parametrize("kw, said", [
    ({"ratio": "0.8"}, "ratio='0.8': must be a number in (0, 1]"),
    ({"ratio": 1.5}, "ratio=1.5: must be in (0, 1]"),
    ({"sigma": float("inf")}, "sigma=inf: must be a finite number above 0"),
    ({"sigma": float("nan")}, "sigma=nan: must be a finite number above 0"),
    ({"sigma": 0}, "sigma=0.0: must be above 0"),
    ({"guided_rounds": 2.5}, "guided_rounds=2.5: must be a whole number 0 or more"),
    ({"max_features": 1.5}, "max_features=1.5: must be a whole number"),
    ({"min_inliers": 3}, "min_inliers=3: must be at least 4"),
    ({"min_inliers": True}, "min_inliers=True: must be a whole number"),
    ({"alpha": "no"}, "alpha='no': must be True or False"),
    ({"alpha": 1}, "alpha=1: must be True or False"),
    ({"threads": -1}, "threads=-1: must be 0 or None (one per core), or more"),
    ({"threads": "2"}, "threads='2': must be a whole number"),
    ({"detector": "surf"}, "detector='surf': must be one of akaze, orb, sift"),
    ({"detector": None}, "detector=None: must be one of"),
    ({"min_overlap_support": 1.0}, "min_overlap_support=1.0: must be in [0, 1)"),
    ({"min_overlap_support": "x"}, "min_overlap_support='x': must be a number"),
    ({"scale": 0.0}, "scale=0.0: must be from 0.01 to 16"),
    ({"max_canvas_megapix": None}, "max_canvas_megapix=None: must be a number above 0"),
    ({"seed": -3}, "seed=-3: must be 0 or more"),
    ({"work_megapix": [0.6]}, "work_megapix=[0.6]: must be a number"),
])
def test_invalid_settings_are_input_errors_that_say_what_is_allowed(kw, said):
    with pytest.raises(InputError, match="invalid setting " + re.escape(said)):
        StitchConfig(**kw)


def test_every_field_is_checked():
    """Each field refuses a string (so no field was forgotten in the rules)."""
    for name in StitchConfig.names():
        with pytest.raises(InputError, match=f"invalid setting {name}="):
            StitchConfig(**{name: "nonsense"})


def test_valid_values_are_normalised():
    cfg = StitchConfig(ratio=np.float32(0.75), guided_rounds=np.int64(3), max_features=2000.0, sigma=1,
                       alpha=np.bool_(True), threads=None)
    assert type(cfg.ratio) is float and cfg.ratio == pytest.approx(0.75)
    assert type(cfg.guided_rounds) is int and cfg.guided_rounds == 3
    assert type(cfg.max_features) is int and type(cfg.sigma) is float
    assert cfg.alpha is True
    import os

    assert cfg.threads is None and cfg.workers == len(os.sched_getaffinity(0))  # the cores it may run on
    assert StitchConfig(threads=0).workers == cfg.workers and StitchConfig(threads=3).workers == 3


def test_overlap_support_follows_the_detector_unless_set():
    from stitcher.config import OVERLAP_SUPPORT

    for d, v in OVERLAP_SUPPORT.items():
        assert StitchConfig(detector=d).overlap_support == v
    assert StitchConfig(min_overlap_support=0.0).overlap_support == 0.0


def test_every_name_the_settings_accept_has_an_implementation_and_no_more():
    """The settings own the names; each stage's registry implements exactly those."""
    from stitcher import config
    from stitcher.compositing.blending import BLENDERS
    from stitcher.compositing.exposure import COMPENSATORS
    from stitcher.compositing.seams import SEAM_FINDERS
    from stitcher.registration.features import DETECTOR_FACTORIES

    assert set(DETECTOR_FACTORIES) == set(config.DETECTORS)
    assert set(COMPENSATORS) == set(config.EXPOSURE_MODES)
    assert set(SEAM_FINDERS) == set(config.SEAM_METHODS)
    assert set(BLENDERS) == set(config.BLENDS)
