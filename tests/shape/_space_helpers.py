"""Analytic car-like TSDFs for the shape-space tests (no asset files, milliseconds to make)."""

import numpy as np

from augkit.shape.grid import GridSpec

SMALL_GRID = GridSpec((32, 16, 16))


def rounded_box_sdf(n, centre, half, radius):
    q = np.abs(n - centre) - (half - radius)
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0) - radius


def car_tsdf(grid, cabin_len=0.5, cabin_x=-0.05, body_h=0.55, radius=0.08):
    """Body slab + cabin on top, in the normalised frame (y down; the box spans y in [-0.5, 0.5])."""
    n = grid.points()
    body = rounded_box_sdf(n, np.array([0, 0.5 - body_h / 2, 0]), np.array([0.5, body_h / 2, 0.5]), radius)
    cab_h = 1.0 - body_h
    cabin = rounded_box_sdf(
        n, np.array([cabin_x, -0.5 + cab_h / 2 + 0.02, 0]), np.array([cabin_len / 2, cab_h / 2 + 0.02, 0.42]), radius
    )
    d = np.minimum(body, cabin)
    return np.clip(d / grid.truncation, -1, 1).reshape(grid.shape).astype(np.float32)


def car_family(grid=SMALL_GRID, n=12, seed=0):
    """(n, X, Y, Z) TSDFs, names, classes (cycling the 4 classes) and dims (l, h, w)."""
    rng = np.random.default_rng(seed)
    classes = ("small_car", "car", "large_car", "suv")
    tsdfs, names, cls, dims = [], [], [], []
    for i in range(n):
        c = classes[i % 4]
        body_h = {"small_car": 0.5, "car": 0.45, "large_car": 0.5, "suv": 0.6}[c] + rng.uniform(-0.04, 0.04)
        cabin = {"small_car": 0.6, "car": 0.5, "large_car": 0.55, "suv": 0.75}[c] + rng.uniform(-0.05, 0.05)
        tsdfs.append(car_tsdf(grid, cabin, rng.uniform(-0.1, 0.05), body_h))
        names.append(f"analytic_{i:02d}")
        cls.append(c)
        dims.append(
            {
                "small_car": (3.6, 1.5, 1.7),
                "car": (4.5, 1.45, 1.8),
                "large_car": (5.0, 1.5, 1.9),
                "suv": (4.7, 1.75, 1.9),
            }[c]
        )
    return np.stack(tsdfs), names, cls, np.array(dims, dtype=np.float64)
