"""A small mesh library per docs/pipeline_formats.md for tests and the bench: toy cars (body,
cabin, wheels) with a procedural texture, used beside real extract-meshes output."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def toy_car(l: float, h: float, w: float, subdivisions: int = 2):
    """A car-shaped triangle mesh (body, cabin, 4 wheels) in the object frame of
    docs/pipeline_formats.md: x forward, y down, z left, origin at the bottom-face centre;
    extents exactly (l, h, w)."""
    import trimesh

    r = 0.32
    body = trimesh.creation.box(extents=(l, 0.5 * h, w))
    body.apply_translation((0, -r * 0.6 - 0.25 * h, 0))
    cabin = trimesh.creation.box(extents=(0.5 * l, h - (r * 0.6 + 0.5 * h), 0.86 * w))
    cabin.apply_translation((-0.05 * l, -(r * 0.6 + 0.5 * h) - cabin.extents[1] / 2, 0))
    parts = [body, cabin]
    for sx in (-1, 1):
        for sz in (-1, 1):
            wh = trimesh.creation.cylinder(radius=r, height=0.22, sections=24)
            wh.apply_translation((sx * 0.33 * l, -r, sz * (w / 2 - 0.11)))
            parts.append(wh)
    m = trimesh.util.concatenate(parts)
    # exact extents: the cabin top is at -h, the wheels touch y = 0
    m.vertices[:, 1] = np.clip(m.vertices[:, 1], -h, 0.0)
    for _ in range(subdivisions):  # 2: 6.5k faces; 3: 26k faces (a library mesh is ~20k)
        m = m.subdivide()
    return m


def make_test_library(folder, n: int = 4, seed: int = 0, subdivisions: int = 2, alphas=None) -> Path:
    """``n`` toy cars; ``alphas``: their source viewpoints (rad; default evenly over (-2.8, 2.8))."""
    import trimesh
    from PIL import Image

    folder = Path(folder)
    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    lines = []
    alphas = np.linspace(-2.8, 2.8, n) if alphas is None else np.asarray(alphas, dtype=np.float64)
    for i in range(n):
        mesh = toy_car(
            *[(4.2, 1.45, 1.75), (3.6, 1.40, 1.65), (4.6, 1.70, 1.90), (4.9, 1.50, 1.85)][i % 4],
            subdivisions=subdivisions,
        )
        lo, hi = mesh.bounds
        ext = hi - lo
        v = mesh.vertices
        uv = np.stack([(v[:, 0] - lo[0]) / ext[0], (v[:, 1] - lo[1]) / ext[1]], 1)
        yy, xx = np.mgrid[0:64, 0:128]
        tex = np.stack([(60 + 150 * xx / 127) % 256, 40 + 30 * (i % 4) + 0 * xx, 200 - 120 * yy / 63], -1)
        tex[(xx // 16 + yy // 16) % 2 == 0] //= 2
        mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex.astype(np.uint8)))
        fname = f"meshes/000000_{i}.glb"
        data = trimesh.exchange.gltf.export_glb(trimesh.Scene(mesh), include_normals=False)
        (folder / fname).write_bytes(data)
        lines.append(
            json.dumps(
                {
                    "file": fname,
                    "frame": "000000",
                    "label_index": i,
                    "class": "Car",
                    "dims_lhw": [float(ext[0]), float(ext[1]), float(ext[2])],
                    "box": [0.0, 1.6, 15.0, float(ext[1]), float(ext[2]), float(ext[0]), 0.0],
                    "alpha": float(alphas[i]),
                    "allo_quat_wxyz": [1.0, 0.0, 0.0, 0.0],
                    "distance_m": 15.0,
                    "latent": [0.0] * 6,
                    "space_sha256": "test",
                    "n_faces": int(len(mesh.faces)),
                    "coverage": {"seen": 1.0, "mirrored": 0.0, "filled": 0.0},
                },
                sort_keys=True,
            )
        )
    (folder / "index.jsonl").write_text("\n".join(lines) + "\n")
    return folder
