r"""What stands in front of a car: depth maps of the occluders a texture must not take colours from.

Two kinds of occluder, both as a per-pixel *nearest occluder depth* (metres, ``inf`` where
nothing is known to be in front):

* the other labelled objects of the frame — their fitted meshes where SHAPES.jsonl has one,
  otherwise their label boxes (a box is a superset of the object, so it errs on the safe side:
  a pixel it wrongly claims is mirrored or filled, never painted with the wrong colour);
* the scene's LIDAR as sparse depth (:func:`augkit.depth.sparse_depth`) without the car's own
  points (those inside its box grown by a margin) and without the ground under it, spread by a
  small minimum filter so that an occluder between two scan lines still covers its pixels.

Depth is the third row of ``P2 @ [X, 1]`` (``docs/pipeline_formats.md``).
"""

from __future__ import annotations

import numpy as np

from augkit.depth import sparse_depth
from augkit.geometry import box_to_corners, points_in_boxes, project
from augkit.geometry.conventions import BOX_FACES
from augkit.texture.raster import Raster, rasterize, window_of
from augkit.texture.texturing import camera_centre, face_normals, object_to_camera

#: The 12 triangles of a box (two per face of :data:`BOX_FACES`), corner indices.
BOX_TRIANGLES = np.concatenate([BOX_FACES[:, [0, 1, 2]], BOX_FACES[:, [0, 2, 3]]])


def mesh_depth(
    verts_cam: np.ndarray, faces: np.ndarray, P2: np.ndarray, image_size, *, closed_outward: bool = False
) -> Raster:
    """Z-buffer of one mesh given in the rectified camera frame, over the window it covers.

    Parameters
    ----------
    verts_cam : (V, 3) float — vertices, rectified camera frame, metres.
    faces : (F, 3) int.
    P2 : (3, 4) float.
    image_size : (width, height).
    closed_outward : the mesh is closed with outward normals (a marching-cubes car): only the
        triangles facing the camera are drawn, the nearest surface being one of them.
    """
    if closed_outward and len(faces):
        n = face_normals(verts_cam, faces)
        faces = faces[(n * (camera_centre(P2) - verts_cam[faces].mean(1))).sum(1) > 0]
    uv, d = project(verts_cam, P2)
    front = d > 0.05
    win = window_of(uv[front], image_size) if front.any() else (0, 0, 0, 0)
    return rasterize(uv, d, faces, win)


def box_depth(box: np.ndarray, P2: np.ndarray, image_size) -> Raster:
    """Z-buffer of a label box ``(x, y, z, h, w, l, ry)`` drawn as its 12 triangles."""
    return mesh_depth(box_to_corners(np.asarray(box, dtype=np.float64)), BOX_TRIANGLES, P2, image_size)


def paste_min(target: np.ndarray, raster: Raster) -> None:
    """``target`` (H, W) float64 full-image depth <- elementwise min with ``raster`` (in place)."""
    x0, y0, x1, y1 = raster.window
    if x1 > x0 and y1 > y0:
        np.minimum(target[y0:y1, x0:x1], raster.depth, out=target[y0:y1, x0:x1])


def lidar_occluder_depth(
    points_rect: np.ndarray,
    box: np.ndarray,
    P2: np.ndarray,
    image_size,
    *,
    own_margin_m: float = 0.3,
    ground_clearance_m: float = 0.2,
    spread_px: tuple[int, int] = (3, 5),
) -> np.ndarray:
    """Nearest-LIDAR-point depth (H, W) float64, ``inf`` where none, for the car in ``box``.

    Parameters
    ----------
    points_rect : (N, 3) float — the scan in the rectified camera frame, metres.
    box : (7,) — the car's label box; its own points (inside the box grown by ``own_margin_m``)
        and points within ``ground_clearance_m`` of the plane it stands on (the road in front of
        it) are left out.
    spread_px : (width, height) of the minimum filter that closes the gaps between points
        (the Velodyne's rows are ~5 px apart at KITTI's focal length, its columns 1-2 px).
    """
    import cv2

    W, H = (int(s) for s in image_size)
    p = np.asarray(points_rect, dtype=np.float64)[:, :3]
    if len(p) == 0:
        return np.full((H, W), np.inf)
    b = np.asarray(box, dtype=np.float64)
    own = points_in_boxes(p, b[None], margin=own_margin_m)[0]
    ground = p[:, 1] > b[1] - ground_clearance_m  # y points down: at or below the car's floor
    keep = ~own & ~ground
    if not keep.any():
        return np.full((H, W), np.inf)
    d = sparse_depth(p[keep], P2, image_size).astype(np.float32)
    d[d <= 0] = np.float32(1e9)
    kw, kh = spread_px
    if kw > 1 or kh > 1:
        d = cv2.erode(d, np.ones((kh, kw), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=1e9)
    out = d.astype(np.float64)
    out[out >= 1e8] = np.inf
    return out


def object_rasters(labels, meshes_obj: dict, P2: np.ndarray, image_size) -> dict[int, Raster]:
    """Z-buffer of every labelled object of a frame (DontCare lines left out), keyed by label line.

    Parameters
    ----------
    labels : :class:`augkit.kitti.Labels` of the frame.
    meshes_obj : {label line: (vertices (V, 3) object frame, faces (F, 3))} — the objects that
        have a mesh (closed, outward normals); every other object is drawn as its label box.
    """
    boxes = labels.boxes
    out = {}
    for j in range(len(labels)):
        if labels.type[j] == "DontCare":
            continue
        if j in meshes_obj:
            v, f = meshes_obj[j]
            out[j] = mesh_depth(object_to_camera(v, boxes[j]), f, P2, image_size, closed_outward=True)
        else:
            out[j] = box_depth(boxes[j], P2, image_size)
    return out


def occluder_map(
    k: int,
    rasters: dict,
    box: np.ndarray,
    points_rect: np.ndarray | None,
    P2: np.ndarray,
    image_size,
    spread_px: tuple[int, int] = (3, 5),
) -> np.ndarray:
    """(H, W) float64 nearest depth of everything but object ``k``: the other objects' rasters and
    the LIDAR (:func:`lidar_occluder_depth` around ``box``; skipped when ``points_rect`` is None)."""
    W, H = (int(s) for s in image_size)
    occ = np.full((H, W), np.inf)
    for j, r in rasters.items():
        if j != k:
            paste_min(occ, r)
    if points_rect is not None:
        np.minimum(occ, lidar_occluder_depth(points_rect, box, P2, image_size, spread_px=spread_px), out=occ)
    return occ
