r"""How well a library mesh reproduces its car: re-render at the source pose, compare with the image.

For each mesh of a frame, loaded back from its GLB (what the render stage gets):

* the mesh is drawn at its source box (``render_fn``: the CPU raster by default, or any
  renderer with the same output, e.g. ``augkit.render`` through the bench);
* its *visible* silhouette is the drawn silhouette minus the pixels where an occluder (the
  frame's other library meshes, the other labels' boxes, the LIDAR) is nearer, as when the
  texture was made;
* against a reference mask of the car's visible pixels (an independent one, e.g.
  annotate-shapes' LIDAR + GrabCut mask, or by default that same visible silhouette):
  **PSNR** of the drawn colours against ``image_2`` inside the mask (where drawn) and the
  **silhouette IoU** of the visible silhouette and the mask.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from augkit.texture.cpu_render import render_textured
from augkit.texture.glb import read_glb
from augkit.texture.visibility import object_rasters, occluder_map


def cpu_render_fn(mesh: tuple, box: np.ndarray, P2: np.ndarray, image_size) -> tuple[np.ndarray, np.ndarray]:
    """Full-frame CPU render of ``mesh = (vertices, faces, uv, texture)`` -> (rgb (H, W, 3) uint8, depth (H, W), 0 =
    none)."""
    W, H = image_size
    rgb, ras = render_textured(*mesh, box, P2, image_size)
    x0, y0, x1, y1 = ras.window
    full = np.zeros((H, W, 3), np.uint8)
    depth = np.zeros((H, W))
    full[y0:y1, x0:x1] = rgb
    depth[y0:y1, x0:x1] = np.where(ras.mask, ras.depth, 0.0)
    return full, depth


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB of two (N, 3) uint8 colour lists (inf when equal, nan when empty)."""
    if len(a) == 0:
        return float("nan")
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else float(10.0 * np.log10(255.0**2 / mse))


def reproduce_frame(
    entries: list[dict],
    lib_dir: str | Path,
    frame,
    *,
    ref_masks: dict | None = None,
    render_fn: Callable | None = None,
    occluder_margin_m: float = 0.2,
    lidar_spread_px: tuple[int, int] = (3, 5),
) -> list[dict]:
    """Re-render every library mesh of one frame at its source pose and score it.

    Parameters
    ----------
    entries : index records of ``frame`` (``MESHLIB/index.jsonl``).
    lib_dir : the library folder (GLB paths are relative to it).
    frame : :class:`augkit.kitti.Frame` the meshes came from.
    ref_masks : {label_index: (H, W) bool} reference visible masks; an entry without one is
        scored against its own visible silhouette (IoU then checks only the round trip).
    render_fn : ``(mesh, box, P2, image_size) -> (rgb (H, W, 3) uint8, depth (H, W) metres, 0 = none)``
        with ``mesh = (vertices, faces, uv, texture)`` from the GLB; default :func:`cpu_render_fn`.

    Returns
    -------
    One dict per entry: ``frame``, ``label_index``, ``psnr_db``, ``iou``, ``n_px`` (mask pixels
    compared), ``reference`` (``"given"`` or ``"self"``), ``rgb`` (H, W, 3) the render,
    ``visible`` (H, W) bool its visible silhouette, ``mask`` (H, W) bool the reference.
    """
    render_fn = render_fn or cpu_render_fn
    lib_dir = Path(lib_dir)
    meshes = {e["label_index"]: read_glb(lib_dir / e["file"]) for e in entries}
    rasters = object_rasters(
        frame.labels, {k: (m[0], m[1]) for k, m in meshes.items()}, frame.calib.P2, frame.image_size
    )
    points = None
    if frame.points_velo is not None and len(frame.points_velo):
        points = frame.calib.velo_to_rect(frame.points_velo[:, :3])
    out = []
    for e in entries:
        k = e["label_index"]
        box = np.asarray(e["box"], dtype=np.float64)
        rgb, depth = render_fn(meshes[k], box, frame.calib.P2, frame.image_size)
        occ = occluder_map(k, rasters, box, points, frame.calib.P2, frame.image_size, lidar_spread_px)
        drawn = depth > 0
        visible = drawn & (occ > depth - occluder_margin_m)
        given = ref_masks is not None and ref_masks.get(k) is not None
        mask = ref_masks[k] if given else visible
        cmp = mask & drawn
        union = int((visible | mask).sum())
        out.append(
            {
                "frame": frame.frame_id,
                "label_index": k,
                "psnr_db": psnr(rgb[cmp], frame.image[cmp]),
                "iou": float((visible & mask).sum() / union) if union else float("nan"),
                "n_px": int(cmp.sum()),
                "reference": "given" if given else "self",
                "rgb": rgb,
                "visible": visible,
                "mask": mask,
            }
        )
    return out
