"""Shared helpers for pipeline tests: comparing homographies over an image grid."""

from __future__ import annotations

import numpy as np


def apply(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.c_[p, np.ones(len(p))] @ np.asarray(H, float).T
    return q[:, :2] / q[:, 2:]


def grid(w: int, h: int, n: int = 10) -> np.ndarray:
    return np.stack(np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n)), -1).reshape(-1, 2)


def grid_distance(H_a: np.ndarray, H_b: np.ndarray, w: int, h: int) -> float:
    """Mean distance (px) between the two maps over an n×n grid of a w×h image."""
    g = grid(w, h)
    return float(np.linalg.norm(apply(H_a, g) - apply(H_b, g), axis=1).mean())
