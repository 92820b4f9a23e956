"""A synthetic car with a known, asymmetric surface colour, drawn by the CPU raster (for known-answer tests)."""

from __future__ import annotations

import numpy as np

from augkit.geometry import project
from augkit.texture.raster import rasterize, window_of
from augkit.texture.texturing import object_to_camera

W, H = 1242, 375
P2 = np.array([[721.5377, 0.0, 609.5593, 44.85728], [0.0, 721.5377, 172.854, 0.2163791], [0.0, 0.0, 1.0, 0.002745884]])
L, HGT, WID = 4.0, 1.5, 1.7


def ellipsoid_car(subdivisions: int = 4):
    """(V, 3), (F, 3): an ellipsoid filling the box (l, h, w) = (4, 1.5, 1.7), object frame, outward faces."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(s.vertices) * np.array([L / 2, HGT / 2, WID / 2]) + np.array([0.0, -HGT / 2, 0.0])
    return v, np.asarray(s.faces, dtype=np.int64)


def surface_colour(p_obj: np.ndarray) -> np.ndarray:
    """(N, 3) float RGB of the car at object-frame points: the left side (z > 0) red-green ramps along
    x and y, the right side (z < 0) a blue pattern: far from the left's, so a copy is unmistakable."""
    x = p_obj[:, 0] / L + 0.5
    y = -p_obj[:, 1] / HGT
    left = np.stack([60 + 180 * x, 40 + 160 * y, np.full(len(x), 30.0)], 1)
    right = np.stack([np.full(len(x), 20.0), 60 + 100 * y, 200 + 40 * np.sin(6 * x)], 1)
    return np.where((p_obj[:, 2] > 0)[:, None], left, right)


def render_scene(verts_obj, faces, box, *, occluder_box=None, bg=(128, 128, 128)):
    """Image (H, W, 3) uint8 of the car (colour :func:`surface_colour`) and, optionally, a pure green
    box in front of it, z-buffered against each other."""
    from augkit.geometry import box_to_corners
    from augkit.texture.visibility import BOX_TRIANGLES

    img = np.empty((H, W, 3), np.uint8)
    img[:] = bg
    v_cam = object_to_camera(verts_obj, box)
    uv, d = project(v_cam, P2)
    ras = rasterize(uv, d, faces, (0, 0, W, H))
    m = ras.mask
    p = (ras.bary[m][:, :, None] * verts_obj[faces[ras.face[m]]]).sum(1)
    img[m] = np.clip(np.rint(surface_colour(p)), 0, 255).astype(np.uint8)
    if occluder_box is not None:
        c = box_to_corners(np.asarray(occluder_box, dtype=np.float64))
        uv_o, d_o = project(c, P2)
        ro = rasterize(uv_o, d_o, BOX_TRIANGLES, (0, 0, W, H))
        front = ro.mask & (ro.depth < ras.depth)
        img[front] = (0, 255, 0)
    return img


def face_texture_colour(tm) -> np.ndarray:
    """(F, 3) float: the texture sampled at each output face's UV centroid."""
    from augkit.texture.raster import sample_bilinear

    xy = tm.texel_xy()[tm.faces].mean(1)
    return sample_bilinear(tm.texture, xy)


def window(verts_obj, box):
    uv, d = project(object_to_camera(verts_obj, box), P2)
    return window_of(uv, (W, H))
