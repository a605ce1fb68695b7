"""Shared fixtures: the real photo sets folder from $STITCHER_REAL_DATA (skip when unset)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def real_data() -> Path:
    root = os.environ.get("STITCHER_REAL_DATA")
    if not root:
        pytest.skip("STITCHER_REAL_DATA is not set; point it at shared/data/real to run real-photo tests")
    p = Path(root)
    if not p.is_dir():
        pytest.skip(f"STITCHER_REAL_DATA={root} is not a folder")
    return p
