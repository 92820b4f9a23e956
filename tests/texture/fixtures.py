"""SHAPES.jsonl records per docs/pipeline_formats.md, for the tests (no fitting: the space's "all" median)."""

from __future__ import annotations

import json
from pathlib import Path


def shape_records(kitti_root, frames, space_path=None, classes=("Car",)) -> list[dict]:
    """One record per labelled instance of ``classes`` in ``frames``, latent = the "all" median."""
    from augkit.kitti import load_frame
    from augkit.resources import bundled_space_path
    from augkit.shape.space import ShapeSpace
    from augkit.texture.records import file_sha256_16

    space_path = Path(bundled_space_path() if space_path is None else space_path)
    space = ShapeSpace.load(space_path)
    sha = file_sha256_16(space_path)
    out = []
    for fid in frames:
        f = load_frame(kitti_root, fid, velodyne=False)
        for k in range(len(f.labels)):
            if f.labels.type[k] not in classes:
                continue
            box = [float(v) for v in f.labels.boxes[k]]
            out.append(
                {
                    "frame": fid,
                    "label_index": k,
                    "class": str(f.labels.type[k]),
                    "box": box,
                    "dims_lhw": [box[5], box[3], box[4]],
                    "latent": [float(v) for v in space.median("all")],
                    "space_sha256": sha,
                    "start_median": "all",
                    "objective": 0.0,
                    "terms": {},
                    "n_points": 0,
                    "mask_source": "none",
                    "mask_iou": None,
                    "points_to_surface_m": None,
                    "quality": {"ok": True, "reason": ""},
                    "seconds": 0.0,
                }
            )
    return out


def write_shapes(path, records) -> Path:
    path = Path(path)
    path.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in records), encoding="utf-8")
    return path
