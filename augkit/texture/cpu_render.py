"""Draw a textured mesh into a camera on the CPU (no OpenGL): the contact sheet and the tests use it.

Unlit, like the render stage draws the library (the texture holds the image's own lighting):
each covered pixel takes the bilinear texture sample at its perspective-correct UV.
"""

from __future__ import annotations

import numpy as np

from augkit.geometry import project
from augkit.texture.raster import Raster, rasterize, sample_bilinear, window_of
from augkit.texture.texturing import object_to_camera


def render_textured(
    vertices_obj: np.ndarray,
    faces: np.ndarray,
    uv: np.ndarray,
    texture: np.ndarray,
    box: np.ndarray,
    P2: np.ndarray,
    image_size,
    window=None,
) -> tuple[np.ndarray, Raster]:
    """Render a textured mesh placed by a label box.

    Parameters
    ----------
    vertices_obj : (V, 3) float — object frame, metres.
    faces : (F, 3) int.
    uv : (V, 2) float — texture coordinates, origin bottom-left (trimesh's convention).
    texture : (Ht, Wt, 3) uint8 RGB.
    box : (7,) — ``x, y, z, h, w, l, ry`` placing the mesh (object -> rectified camera frame).
    P2 : (3, 4).
    image_size : (width, height).
    window : (x0, y0, x1, y1) pixels to draw, end exclusive (default: the mesh's own window).

    Returns
    -------
    rgb : (h, w, 3) uint8 over the window, 0 where the mesh does not cover.
    raster : the :class:`Raster` (depth, face, barycentrics; ``raster.mask`` is the silhouette).
    """
    v_cam = object_to_camera(vertices_obj, box)
    pix, d = project(v_cam, P2)
    if window is None:
        window = window_of(pix[d > 0.05], image_size)
    ras = rasterize(pix, d, faces, window)
    h, w = ras.depth.shape
    rgb = np.zeros((h, w, 3), np.uint8)
    m = ras.mask
    if m.any():
        Ht, Wt = texture.shape[:2]
        corner_uv = np.asarray(uv, dtype=np.float64)[np.asarray(faces)[ras.face[m]]]  # (n, 3, 2)
        st = (ras.bary[m][:, :, None] * corner_uv).sum(1)
        xy = np.stack([st[:, 0] * Wt - 0.5, (1.0 - st[:, 1]) * Ht - 0.5], 1)
        rgb[m] = np.clip(np.rint(sample_bilinear(texture, xy)), 0, 255).astype(np.uint8)
    return rgb, ras
