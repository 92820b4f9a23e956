"""The contact sheet of a mesh library: each mesh at its source viewpoint beside its image crop.

One cell per mesh (index order): the image crop around the car's label box, the GLB drawn
at its source pose over grey (the CPU raster: what the texture gives, including the mirrored
and filled parts where the car was hidden), and the GLB turned by 180 deg about its vertical
axis in the same place (the hidden side, made by mirroring). The caption gives frame / label
line, PSNR and silhouette IoU of the re-render (:mod:`augkit.texture.quality`) and the
seen / mirrored / filled coverage, and a second line the quality score
(:mod:`augkit.formats.quality`): a mesh that ``render``'s default gate (``gate``) leaves out
is framed in red and its line says why (``EXCLUDED: resolution 18.9 px/m < 20``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from augkit.formats.quality import DEFAULT_GATE, reasons
from augkit.io import atomic_path
from augkit.kitti import load_frame, read_mask
from augkit.texture.cpu_render import render_textured
from augkit.texture.glb import read_glb
from augkit.texture.library import read_index
from augkit.texture.quality import reproduce_frame

_BG = np.array([90, 90, 90], np.uint8)


def _fit(img: np.ndarray, h: int, max_w: int) -> np.ndarray:
    import cv2

    s = min(h / img.shape[0], max_w / img.shape[1])
    size = (max(1, int(round(img.shape[1] * s))), max(1, int(round(img.shape[0] * s))))
    out = cv2.resize(img, size, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    canvas = np.full((h, max(size[0], 1), 3), 255, np.uint8)
    y = (h - out.shape[0]) // 2
    canvas[y : y + out.shape[0]] = out
    return canvas


def contact_sheet(
    lib_dir: str | os.PathLike,
    kitti_root: str | os.PathLike,
    out_png: str | os.PathLike,
    *,
    tile_h: int = 80,
    columns: int = 2,
    max_meshes: int | None = None,
    ref_masks: dict | None = None,
    masks_dir: str | os.PathLike | None = None,
    gate: float | None = None,
) -> list[dict]:
    """Draw the library's contact sheet to ``out_png`` (atomically); returns the per-mesh scores.

    Parameters
    ----------
    lib_dir : the library folder (``index.jsonl``, ``meshes/``).
    kitti_root : the KITTI root the library was extracted from.
    tile_h : height of each tile, pixels.
    columns : cells per row.
    max_meshes : draw only the first ones.
    ref_masks : {(frame, label_index): (H, W) bool} reference masks for the scores
        (:func:`augkit.texture.quality.reproduce_frame`); default: each mesh's own visible silhouette
        (then the caption gives no IoU: it would only check the round trip).
    masks_dir : ``mask_2``-format instance masks ``NNNNNN.png``, the reference where a frame has one.
    gate : the quality gate the sheet marks excluded meshes by (default ``render``'s,
        :data:`augkit.formats.quality.DEFAULT_GATE`).
    """
    import cv2

    gate = DEFAULT_GATE if gate is None else float(gate)

    lib_dir = Path(lib_dir)
    entries = read_index(lib_dir)[:max_meshes]
    by_frame: dict[str, list[dict]] = {}
    for e in entries:
        by_frame.setdefault(e["frame"], []).append(e)
    cells, scores = [], []
    for fid, es in by_frame.items():
        frame = load_frame(kitti_root, fid)
        W, H = frame.image_size
        refs = None if ref_masks is None else {k: m for (f, k), m in ref_masks.items() if f == fid}
        if masks_dir is not None and (Path(masks_dir) / f"{fid}.png").is_file():
            inst = read_mask(Path(masks_dir) / f"{fid}.png", frame.image_size, len(frame.labels))
            refs = {**(refs or {}), **{e["label_index"]: inst == e["label_index"] + 1 for e in es}}
        res = reproduce_frame(es, lib_dir, frame, ref_masks=refs)
        for e, r in zip(es, res):
            x1, y1, x2, y2 = frame.labels.bbox[e["label_index"]]
            mx, my = 0.08 * (x2 - x1) + 4, 0.08 * (y2 - y1) + 4
            a0, b0 = int(max(0, np.floor(x1 - mx))), int(max(0, np.floor(y1 - my)))
            a1, b1 = int(min(W, np.ceil(x2 + mx) + 1)), int(min(H, np.ceil(y2 + my) + 1))
            crop = frame.image[b0:b1, a0:a1]
            drawn = r["rgb"][b0:b1, a0:a1].copy()
            cover = r["rgb"][b0:b1, a0:a1].any(2)
            drawn[~cover] = _BG
            box = np.asarray(e["box"], dtype=np.float64)
            back_box = box.copy()
            back_box[6] += np.pi
            mesh = read_glb(lib_dir / e["file"])
            back, ras = render_textured(*mesh, back_box, frame.calib.P2, frame.image_size, window=(a0, b0, a1, b1))
            back[~ras.mask] = _BG
            max_w = 3 * tile_h
            tiles = [_fit(t, tile_h, max_w) for t in (crop, drawn, back)]
            gap = np.full((tile_h, 3, 3), 255, np.uint8)
            row = np.concatenate([tiles[0], gap, tiles[1], gap, tiles[2]], 1)
            cov = e["coverage"]
            iou = f"IoU {r['iou']:.2f}  " if r["reference"] == "given" else ""
            text = (
                f"{fid}/{e['label_index']} {e['distance_m']:.0f} m  {r['psnr_db']:.1f} dB  {iou}"
                f"seen/mirr/fill {100 * cov['seen']:.0f}/{100 * cov['mirrored']:.0f}/{100 * cov['filled']:.0f}%"
            )
            q = e.get("quality")
            score = q.get("score") if isinstance(q, dict) else None
            excluded = score is not None and score < gate
            if score is None:
                text2 = "quality: ungraded (library before format 2)"
            elif excluded:
                text2 = f"EXCLUDED q {score:.2f}: {reasons(e, gate)}"
            else:
                text2 = (
                    f"q {score:.2f}  {e.get('texels_per_m', 0):.0f} px/m  contamination {e.get('contamination', 0):.2f}"
                )
            cap = np.full((28, row.shape[1], 3), 255, np.uint8)
            cv2.putText(cap, text, (2, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.34, (0, 0, 0), 1, cv2.LINE_AA)
            cv2.putText(
                cap,
                text2,
                (2, 24),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.34,
                (200, 0, 0) if excluded else (0, 0, 0),
                1,
                cv2.LINE_AA,
            )
            cell = np.concatenate([cap, row], 0)
            if excluded:
                cell = cell.copy()
                cell[:2], cell[-2:], cell[:, :2], cell[:, -2:] = (220, 0, 0), (220, 0, 0), (220, 0, 0), (220, 0, 0)
            cells.append(cell)
            scores.append(
                {
                    **{k: v for k, v in r.items() if k not in ("rgb", "visible", "mask")},
                    "quality": score,
                    "excluded": bool(excluded),
                }
            )
    if not cells:
        raise ValueError(f"{lib_dir}: the library has no mesh to draw")
    cw = max(c.shape[1] for c in cells)
    ch = cells[0].shape[0]
    pad = lambda c: np.concatenate([c, np.full((ch, cw - c.shape[1], 3), 255, np.uint8)], 1)  # noqa: E731
    rows = []
    for i in range(0, len(cells), columns):
        part = [pad(c) for c in cells[i : i + columns]]
        part += [np.full((ch, cw, 3), 255, np.uint8)] * (columns - len(part))
        rows.append(np.concatenate(sum(([p, np.full((ch, 8, 3), 255, np.uint8)] for p in part), [])[:-1], 1))
    sheet = np.concatenate(sum(([r, np.full((6, rows[0].shape[1], 3), 255, np.uint8)] for r in rows), [])[:-1], 0)
    with atomic_path(out_png) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(sheet[:, :, ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
            raise OSError(f"{out_png}: cannot write the contact sheet")
    return scores
