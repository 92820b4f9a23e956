"""Reflectance statistics of the LIDAR returns inside labelled boxes.

extract-meshes stores them in each MESHLIB record (``reflectance_median``, ``reflectance_deciles``,
``reflectance_points``: ``docs/pipeline_formats.md``); render's LIDAR resimulation draws the
reflectance of an inserted car's returns from them (:mod:`augkit.augment.lidar`).
"""

from __future__ import annotations

import numpy as np

from augkit.geometry import points_in_boxes

__all__ = ["MIN_REFLECTANCE_POINTS", "box_reflectance", "deciles", "reflectance_fields"]

#: Fewest returns inside a box for a reflectance statistic.
MIN_REFLECTANCE_POINTS = 5


def box_reflectance(points_velo, calib, boxes) -> tuple[list | None, int]:
    """The 0, 10, ..., 100 % quantiles (11 values, 4 decimals) of the reflectance of the
    scan's returns inside label boxes (rectified frame, the lowest 10 cm left out: road
    returns), and how many there were; None below :data:`MIN_REFLECTANCE_POINTS` returns."""
    b = np.atleast_2d(np.asarray(boxes, dtype=np.float64)).copy()
    if len(b) == 0 or points_velo is None or len(points_velo) == 0:
        return None, 0
    b[:, 3] -= 0.1  # y is the bottom; shrinking h from the top and then ...
    b[:, 1] -= 0.1  # ... raising the bottom 10 cm keeps the top where it was
    pts = calib.velo_to_rect(np.asarray(points_velo)[:, :3])
    inside = np.atleast_2d(points_in_boxes(pts, b)).any(0)
    n = int(inside.sum())
    if n < MIN_REFLECTANCE_POINTS:
        return None, n
    return deciles(np.asarray(points_velo)[inside, 3]), n


def deciles(r) -> list:
    return [round(float(v), 4) for v in np.percentile(np.asarray(r, dtype=np.float64), np.arange(0, 101, 10))]


def reflectance_fields(points_velo, calib, box) -> dict:
    """The MESHLIB record's reflectance fields of a source car (``docs/pipeline_formats.md``)."""
    q, n = box_reflectance(points_velo, calib, box) if points_velo is not None else (None, 0)
    return {"reflectance_median": None if q is None else q[5], "reflectance_deciles": q, "reflectance_points": n}
