"""Known-answer novel views of extract-meshes' textures: what augmentation draws, against the truth.

Scenes: textured car models whose every surface colour is known — three CC0 Quaternius cars
(``data/car_models``, their material colours) and three CAD shells of the parametric family
(seed 7, not the bundled space's members) with a procedural high-frequency texture (a 12 cm
two-colour checker times a stripe pattern, a function of the object-frame point) — placed in
threes on the ground plane of real bundled KITTI frames (each frame's own image as background
and its calib): a *target* at 13-20 m, a car 4-6 m in front of it that hides part of it, and a
car beside it. The image is composited with 2 x 2 supersampling (outline pixels blend with the
background, as a camera's do); the scan is the simulated HDL-64E (``augkit.lab.lidar_sim``); labels
are the true boxes (written with KITTI's 2 decimals). Then exactly what a user runs:
:func:`augkit.annotate.annotate_frames` (no masks: annotate-shapes derives them) and
:func:`augkit.texture.extract_library`, once with the clean texel selection (this code) and
once with ``TextureConfig.legacy()`` (format 1's selection, byte-identical to the code before).

Each extracted mesh (GLB, placed by its label box) is drawn at its true pose turned by +-5 and
+-10 deg about its vertical axis, at its source distance and moved along its ray (x, z scaled by
1.25, 0.8, 2 and 3), beside the true model drawn the same way (CPU raster, flat colours). The
texture is read the way the GLB's sampler reads it (``LINEAR_MIPMAP_LINEAR``): trilinear between
levels of its mipmap chain (2 x 2 box-filter halvings), at the level a view moved x``f`` along its
ray reads, ``log2(f)`` (its texels per pixel; level 0, plain bilinear, at ``f <= 1``). Per view:

* **PSNR** inside the true car's mask (where the extracted mesh is drawn too);
* **contamination**: the fraction of the drawn pixels with a texel of the source image (seen or
  mirrored, not the fill palette) whose source pixel is not one of the true car's own pixels
  there (a pixel entirely covered by the car and nothing nearer, from the scene's own render);
* **mip contamination**: over the same pixels, the mean weight the (mipmapped) lookup gives to
  texels that are foreign source pixels (texels the atlas fill replaced count as the car's own:
  they are means of its read pixels).

And per mesh, the index's ``contamination`` estimate against the measured one (Spearman).

    .venv/bin/python bench/bench_texture_novel.py [--no-cache] [--atlas-figure docs/texture_atlas_fill.png]

Everything derived is cached under ``out/bench_cache/texture_novel/`` (the scenes and
SHAPES.jsonl, keyed by this file and the simulator). About 2-4 min on 2 cores from scratch.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

CACHE = REPO / "out" / "bench_cache" / "texture_novel"
CC0 = ("quaternius_Taxi", "quaternius_SUV", "quaternius_NormalCar1")
SHELLS = (("car", 0), ("suv", 0), ("small_car", 1))
SHELL_SEED = 7
BACKGROUNDS = ("000000", "000001", "000002", "000004")
SS = 2
YAWS_DEG = (-10, -5, 5, 10)
RAY_SCALES = (1.0, 1.25, 0.8, 2.0, 3.0)


# ---------------------------------------------------------------------------------- cars
def _checker(p: np.ndarray, a, b) -> np.ndarray:
    """(N, 3) float: the procedural high-frequency texture of a CAD shell at object points."""
    cell = np.floor(p[:, 0] / 0.12) + np.floor(p[:, 1] / 0.12) + np.floor(p[:, 2] / 0.12)
    base = np.where((cell % 2 == 0)[:, None], np.asarray(a, float), np.asarray(b, float))
    stripe = 0.75 + 0.25 * np.sin(p[:, 0] * 2 * np.pi / 0.31 + 1.7 * p[:, 1] * 2 * np.pi / 0.23)
    return base * stripe[:, None]


def load_cars():
    """[(name, vertices (V, 3) object frame, faces (F, 3), colour_fn(face_ids, points_obj) -> (N, 3))]."""
    import trimesh

    from augkit.shape import assets
    from augkit.shape.parametric import parametric_asset

    recs = {r.name: r for r in assets.bundled_manifest()}
    out = []
    for name in CC0:
        rec = recs[name]
        m = assets.load_asset(rec)
        scene = trimesh.load(REPO / rec.path, process=False)
        parts = scene.dump() if isinstance(scene, trimesh.Scene) else [scene]
        cols = np.concatenate(
            [np.tile(np.asarray(g.visual.material.diffuse[:3], float), (len(g.faces), 1)) for g in parts]
        )
        assert len(cols) == len(m.faces), name
        cols = np.clip(cols * 1.35 + 12, 0, 255)
        out.append((name, np.asarray(m.vertices, float), np.asarray(m.faces, np.int64), lambda f, p, c=cols: c[f]))
    palettes = (((200, 40, 40), (240, 220, 200)), ((30, 90, 200), (230, 230, 60)), ((40, 160, 70), (250, 250, 250)))
    for (cls, i), (a, b) in zip(SHELLS, palettes):
        rec, m = parametric_asset(cls, i, SHELL_SEED)
        out.append(
            (
                f"shell_{cls}_{i}",
                np.asarray(m.vertices, float),
                np.asarray(m.faces, np.int64),
                lambda f, p, a=a, b=b: _checker(p, a, b),
            )
        )
    return out


def _dims(v):
    lo, hi = v.min(0), v.max(0)
    return hi - lo  # l, h, w (x, y, z extents)


# ---------------------------------------------------------------------------------- scenes
def _draw(cars_placed, P, size):
    """Raster of several placed cars: (face raster, car id per pixel, colour (H, W, 3) float, depth)."""
    from augkit.geometry import project
    from augkit.texture.raster import rasterize
    from augkit.texture.texturing import object_to_camera

    W, H = size
    Vs, Fs, ids, off = [], [], [], 0
    for ci, (V, F, box) in enumerate(cars_placed):
        Vs.append(object_to_camera(V, box))
        Fs.append(F + off)
        ids.append(np.full(len(F), ci))
        off += len(V)
    Vc, Fc, idc = np.concatenate(Vs), np.concatenate(Fs), np.concatenate(ids)
    uv, d = project(Vc, P)
    ras = rasterize(uv, d, Fc, (0, 0, W, H))
    return ras, Fc, idc, np.concatenate([V for V, _, _ in cars_placed])


def _colour(ras, Fc, idc, Vobj, starts, colour_fns):
    """Per-pixel true colour (H, W, 3) float and car id (-1: none) of a raster of placed cars."""
    h, w = ras.depth.shape
    col = np.zeros((h, w, 3))
    cid = np.full((h, w), -1)
    m = ras.mask
    f = ras.face[m]
    car = idc[f]
    p = (ras.bary[m][:, :, None] * Vobj[Fc[f]]).sum(1)
    c = np.zeros((len(f), 3))
    for ci, fn in enumerate(colour_fns):
        s = car == ci
        if s.any():
            c[s] = fn(f[s] - starts[ci], p[s])
    col[m] = c
    cid[m] = car
    return col, cid


def make_scenes(cars, root: Path, seed: int = 0):
    """Write the KITTI root; returns [(frame, [(label line, car index, true box)])] and the true
    own-pixel masks {(frame, line): (H, W) bool}."""
    import cv2

    from augkit.geometry import bev_iou
    from augkit.kitti import Labels, load_frame, write_label, write_velodyne
    from augkit.kitti.calib import write_calib
    from augkit.lab.lidar_sim import Hdl64e, scan
    from augkit.resources import bundled_kitti_root

    rng = np.random.default_rng(seed)
    tr = root / "training"
    if tr.exists():
        shutil.rmtree(tr)
    (tr / "image_2").mkdir(parents=True)
    scenes, own = [], {}
    order = rng.permutation(len(cars))
    for s, bg in enumerate(BACKGROUNDS):
        ref = load_frame(bundled_kitti_root(), bg)
        calib, (W, H) = ref.calib, ref.image_size
        ground_y = calib.velo_to_rect(np.zeros((1, 3)))[0][1] + Hdl64e().mount_height_m
        idx = [int(order[(3 * s + j) % len(cars)]) for j in range(3)]
        for _ in range(500):
            side = rng.choice([-1, 1])
            zt = rng.uniform(13, 20)
            xt = side * rng.uniform(1.0, 4.0)
            ryt = float(rng.choice([np.pi / 2, -np.pi / 2]) + rng.normal(0, 0.35))
            zo = zt - rng.uniform(4, 6)
            xo = xt * zo / zt - side * rng.uniform(0.6, 1.6)
            ryo = float(rng.uniform(-np.pi, np.pi))
            xn = xt + side * rng.uniform(4.8, 6.0)
            zn = zt + rng.uniform(-1.5, 1.5)
            ryn = float(ryt + rng.normal(0, 0.3))
            boxes = []
            for ci, (x, z, ry) in zip(idx, ((xt, zt, ryt), (xo, zo, ryo), (xn, zn, ryn))):
                l, h, w = _dims(cars[ci][1])
                boxes.append(np.array([x, ground_y, z, h, w, l, ry]))
            boxes = np.array(boxes)
            grown = boxes + [0, 0, 0, 0.6, 0.6, 0.6, 0]
            ok = all(bev_iou(grown[i][None], grown[j][None])[0, 0] == 0 for i in range(3) for j in range(i + 1, 3))
            if not ok:
                continue
            placed = [(cars[ci][1], cars[ci][2], b) for ci, b in zip(idx, boxes)]
            # Each car alone: its full silhouette (all of it inside the image) and the target's
            # visible fraction (15-55 % hidden by the car in front).
            full = []
            for V, F, b in placed:
                r1, _, _, _ = _draw([(V, F, b)], calib.P2, (W, H))
                full.append(r1.mask)
            inside = all(m.any() and not (m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any()) for m in full)
            r, Fc, idc, Vobj = _draw(placed, calib.P2, (W, H))
            cid = np.where(r.mask, idc[np.maximum(r.face, 0)], -1)
            vis_t = (cid == 0).sum() / max(full[0].sum(), 1)
            if inside and 0.45 < vis_t < 0.85:
                break
        else:
            raise RuntimeError(f"scene {s}: no placement found")
        # The image: 2 x 2 samples per pixel, the background's pixel where no car.
        S = np.array([[SS, 0, (SS - 1) / 2], [0, SS, (SS - 1) / 2], [0, 0, 1.0]])
        rh, Fc, idc, Vobj = _draw(placed, S @ calib.P2, (W * SS, H * SS))
        fstarts = np.cumsum([0] + [len(F) for _, F, _ in placed])[:-1]
        col, cid = _colour(rh, Fc, idc, Vobj, fstarts, [cars[ci][3] for ci in idx])
        bgh = np.repeat(np.repeat(ref.image.astype(float), SS, 0), SS, 1)
        img = np.where((cid >= 0)[..., None], col, bgh)
        img = np.rint(img.reshape(H, SS, W, SS, 3).mean((1, 3))).astype(np.uint8)
        cid_b = cid.reshape(H, SS, W, SS)
        fid = f"{s:06d}"
        for j in range(3):
            own[(fid, j)] = (cid_b == j).all((1, 3))
        meshes = []
        import trimesh

        from augkit.texture.texturing import object_to_camera

        for V, F, b in placed:
            meshes.append(trimesh.Trimesh(object_to_camera(V, b), F, process=False))
        pts, _ = scan(meshes, calib, ground_y, rng)
        bb, occl = [], []
        cid1 = np.where(r.mask, idc[np.maximum(r.face, 0)], -1)
        for j, m in enumerate(full):
            ys, xs = np.nonzero(m)
            bb.append([xs.min(), ys.min(), xs.max(), ys.max()])
            v = (cid1 == j).sum() / m.sum()
            occl.append(0 if v > 0.8 else 1 if v > 0.5 else 2)
        alpha = boxes[:, 6] - np.arctan2(boxes[:, 0], boxes[:, 2])
        labels = Labels(
            np.array(["Car"] * 3),
            np.zeros(3),
            np.array(occl),
            alpha,
            np.array(bb, float),
            boxes[:, 3:6].copy(),
            boxes[:, :3].copy(),
            boxes[:, 6].copy(),
        )
        write_label(tr / "label_2" / f"{fid}.txt", labels)
        write_calib(tr / "calib" / f"{fid}.txt", calib)
        write_velodyne(tr / "velodyne" / f"{fid}.bin", pts)
        cv2.imwrite(str(tr / "image_2" / f"{fid}.png"), img[:, :, ::-1])
        scenes.append((fid, [(j, ci, boxes[j].tolist()) for j, ci in enumerate(idx)]))
    return scenes, own


# ---------------------------------------------------------------------------------- views
def _mips(tex4: np.ndarray, n: int) -> list:
    """Levels 0..n of a (Ht, Wt, C) float texture's mipmap chain (2 x 2 box halvings, sizes floored)."""
    out = [tex4]
    for _ in range(n):
        t = out[-1]
        h, w = max(t.shape[0] // 2, 1), max(t.shape[1] // 2, 1)
        if t.shape[0] > 1 and t.shape[1] > 1:
            t = t[: 2 * h, : 2 * w].reshape(h, 2, w, 2, -1).mean((1, 3))
        out.append(t)
    return out


def _render_glb(mesh, box, P2, size, foreign_tex=None, level=0.0):
    """(rgb (H, W, 3) float, drawn (H, W) bool, texel pixel (H, W, 2) int of image_2 or -1 for palette,
    foreign weight (H, W) float); the texture read trilinearly at mip ``level``, with
    ``foreign_tex`` (Ht, Wt) as a fourth channel."""
    from augkit.geometry import project
    from augkit.texture.raster import rasterize, sample_bilinear
    from augkit.texture.texturing import object_to_camera

    V, F, uv, tex = mesh
    W, H = size
    pix, d = project(object_to_camera(V, box), P2)
    ras = rasterize(pix, d, F, (0, 0, W, H))
    m = ras.mask
    st = (ras.bary[m][:, :, None] * uv[F[ras.face[m]]]).sum(1)
    Ht, Wt = tex.shape[:2]
    xy = np.stack([st[:, 0] * Wt - 0.5, (1.0 - st[:, 1]) * Ht - 0.5], 1)
    fg = np.zeros((Ht, Wt)) if foreign_tex is None else foreign_tex
    k0 = int(np.floor(level))
    chain = _mips(np.concatenate([tex.astype(np.float64), fg[..., None]], 2), k0 + 1)
    val = 0.0
    for k, wk in ((k0, 1.0 - (level - k0)), (k0 + 1, level - k0)):
        if wk > 0:
            t = chain[k]
            val = val + wk * sample_bilinear(
                t, np.stack([st[:, 0] * t.shape[1] - 0.5, (1.0 - st[:, 1]) * t.shape[0] - 0.5], 1)
            )
    rgb = np.zeros((H, W, 3))
    rgb[m] = val[:, :3]
    fw = np.zeros((H, W))
    fw[m] = val[:, 3]
    texel = np.full((H, W, 2), -1, np.int64)
    texel[m] = np.rint(xy).astype(np.int64)
    return rgb, m, texel, fw


def evaluate(lib: Path, scenes, cars, own, root: Path):
    from augkit.kitti import load_frame
    from augkit.texture import read_index
    from augkit.texture.glb import read_glb

    idx = {(e["frame"], e["label_index"]): e for e in read_index(lib)}
    rows = []
    for fid, items in scenes:
        frame = load_frame(root, fid, velodyne=False)
        P2, size = frame.calib.P2, frame.image_size
        for j, ci, tbox in items:
            e = idx.get((fid, j))
            if e is None:
                continue
            mesh = read_glb(lib / e["file"])
            lbox = np.asarray(e["box"], float)
            tbox = np.asarray(tbox, float)
            x0, y0, x1, y1 = e["texture_crop"]
            mine = own[(fid, j)]
            # Texels that are foreign source pixels: the crop's raw image pixels (the fill's
            # replaced ones differ from them) that are not the true car's own.
            tex = mesh[3]
            fgt = np.zeros(tex.shape[:2])
            hc, wc = min(y1 - y0, tex.shape[0]), min(x1 - x0, tex.shape[1])
            raw = frame.image[y0 : y0 + hc, x0 : x0 + wc]
            fgt[:hc, :wc] = (tex[:hc, :wc] == raw).all(-1) & ~mine[y0 : y0 + hc, x0 : x0 + wc]
            V, F, fn = cars[ci][1], cars[ci][2], cars[ci][3]
            for f in RAY_SCALES:
                for yaw in YAWS_DEG:

                    def moved(b):
                        b = b.copy()
                        b[[0, 2]] *= f
                        b[6] += np.radians(yaw)
                        return b

                    rgb, drawn, texel, fw = _render_glb(mesh, moved(lbox), P2, size, fgt, float(np.log2(max(f, 1.0))))
                    r, Fc, idc, Vobj = _draw([(V, F, moved(tbox))], P2, size)
                    tcol, tid = _colour(r, Fc, idc, Vobj, [0], [fn])
                    tmask = tid >= 0
                    cmp = tmask & drawn
                    err = ((np.clip(np.rint(rgb[cmp]), 0, 255) - np.clip(np.rint(tcol[cmp]), 0, 255)) ** 2).mean()
                    tx = texel[cmp]
                    in_crop = (tx[:, 0] >= 0) & (tx[:, 1] >= 0) & (tx[:, 1] < y1 - y0) & (tx[:, 0] < x1 - x0)
                    sx, sy = tx[in_crop, 0] + x0, tx[in_crop, 1] + y0
                    foreign = ~mine[np.clip(sy, 0, size[1] - 1), np.clip(sx, 0, size[0] - 1)]
                    pal = ~in_crop
                    fwc = fw[cmp][in_crop]
                    d2 = ((np.clip(np.rint(rgb[cmp]), 0, 255) - np.clip(np.rint(tcol[cmp]), 0, 255)) ** 2).mean(1)
                    rows.append(
                        {
                            "mse_fill": float(d2[pal].sum()),
                            "n_fill": int(pal.sum()),
                            "mse_tex": float(d2[~pal].sum()),
                        }
                    )
                    rows[-1].update(
                        {
                            "mesh": f"{fid}_{j}",
                            "car": cars[ci][0],
                            "role": ("target", "front", "beside")[j],
                            "scale": f,
                            "yaw": yaw,
                            "mse": float(err),
                            "n": int(cmp.sum()),
                            "iou": float(cmp.sum() / max((tmask | drawn).sum(), 1)),
                            "n_tex": int(in_crop.sum()),
                            "n_foreign": int(foreign.sum()),
                            "w_foreign": float(fwc.sum()),
                            "est": e["contamination"],
                            "score": e["quality"]["score"],
                        }
                    )
    return rows


def _psnr(rows):
    n = sum(r["n"] for r in rows)
    mse = sum(r["mse"] * r["n"] for r in rows) / max(n, 1)
    return float(10 * np.log10(255**2 / mse)) if mse > 0 else float("inf")


def _psnr_part(rows, part):
    n = sum(r["n_fill"] if part == "fill" else r["n"] - r["n_fill"] for r in rows)
    mse = sum(r["mse_" + part] for r in rows) / max(n, 1)
    return float(10 * np.log10(255**2 / mse)) if mse > 0 else float("inf"), n


def _cont(rows):
    return sum(r["n_foreign"] for r in rows) / max(sum(r["n_tex"] for r in rows), 1)


def _mcont(rows):
    return sum(r["w_foreign"] for r in rows) / max(sum(r["n_tex"] for r in rows), 1)


def _atlas_figure(path: Path, lib_raw: Path, lib_fill: Path, scenes) -> None:
    """The atlas of the first scene's target car: raw crop (top row) and filled (bottom row), mip levels 0-2."""
    from PIL import Image

    from augkit.texture import read_index
    from augkit.texture.glb import read_glb

    fid = scenes[0][0]
    rows = []
    for lib in (lib_raw, lib_fill):
        e = next(e for e in read_index(lib) if e["frame"] == fid and e["label_index"] == 0)
        tex = read_glb(lib / e["file"])[3].astype(np.float64)
        Ht, Wt = tex.shape[:2]
        cells = []
        for k, t in enumerate(_mips(tex, 2)):
            s = 2**k
            big = np.repeat(np.repeat(t, s, 0), s, 1)[:Ht, :Wt]
            pad = np.zeros((Ht, Wt, 3))
            pad[: big.shape[0], : big.shape[1]] = big
            cells.append(np.repeat(np.repeat(pad, 2, 0), 2, 1))
            cells.append(np.full((2 * Ht, 6, 3), 255.0))
        rows.append(np.concatenate(cells[:-1], 1))
        rows.append(np.full((6, rows[-1].shape[1], 3), 255.0))
    Image.fromarray(np.clip(np.rint(np.concatenate(rows[:-1], 0)), 0, 255).astype(np.uint8)).save(path)
    print(f"atlas figure: {path} (mesh {fid}_0)")


def _code_key() -> str:
    import inspect

    h = hashlib.sha1((REPO / "augkit/lab/lidar_sim.py").read_bytes())
    for fn in (load_cars, _checker, _draw, _colour, make_scenes):
        h.update(inspect.getsource(fn).encode())
    h.update(repr((CC0, SHELLS, SHELL_SEED, BACKGROUNDS, SS)).encode())
    return h.hexdigest()[:12]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument(
        "--try",
        dest="tries",
        action="append",
        default=[],
        help="extra variant of the clean selection as FIELD=VALUE[,FIELD=VALUE] of TextureConfig (repeatable)",
    )
    ap.add_argument(
        "--atlas-figure",
        metavar="PNG",
        default=None,
        help="write one target car's atlas, raw crop (top) and filled (bottom), at mip levels 0, 1 and 2"
        " (4x / 2x / 1x nearest, coarse levels shown at level 0's size)",
    )
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(2)
    from augkit.annotate import annotate_frames
    from augkit.texture import TextureConfig, extract_library

    t0 = time.perf_counter()
    cars = load_cars()
    root = CACHE / "scenes"
    stamp = CACHE / "scenes.json"
    shapes = CACHE / "SHAPES.jsonl"
    key = _code_key()
    if not args.no_cache and stamp.is_file() and json.loads(stamp.read_text())["key"] == key and shapes.is_file():
        scenes = json.loads(stamp.read_text())["scenes"]
        own = {}
        for k in json.loads(stamp.read_text())["own"]:
            f, j = k.split("/")
            own[(f, int(j))] = np.load(CACHE / "own" / f"{f}_{j}.npy")
        print(f"scenes and SHAPES.jsonl from the cache ({CACHE})")
    else:
        CACHE.mkdir(parents=True, exist_ok=True)
        scenes, own = make_scenes(cars, root)
        (CACHE / "own").mkdir(exist_ok=True)
        for (f, j), m in own.items():
            np.save(CACHE / "own" / f"{f}_{j}.npy", m)
        for p in (shapes, shapes.with_name(shapes.name + ".partial"), shapes.with_name(shapes.name + ".settings.json")):
            p.unlink(missing_ok=True)
        t = time.perf_counter()
        annotate_frames(root, [s[0] for s in scenes], shapes, progress=True)
        print(f"annotate-shapes: {sum(len(s[1]) for s in scenes)} cars in {time.perf_counter() - t:.0f} s")
        stamp.write_text(json.dumps({"key": key, "scenes": scenes, "own": [f"{f}/{j}" for f, j in own]}))
    res = {}
    variants = [
        ("before (legacy selection)", TextureConfig.legacy()),
        ("after (clean pixels)", TextureConfig()),
        ("clean, raw crop (no atlas fill)", TextureConfig(atlas_fill=False)),
    ]
    from dataclasses import replace

    for t in args.tries:
        kv = {}
        for part in t.split(","):
            k, v = part.split("=")
            kv[k] = type(getattr(TextureConfig(), k))(float(v))
        variants.append((t, replace(TextureConfig(), **kv)))
    for vi, (name, cfg) in enumerate(variants):
        lib = CACHE / f"LIB_{vi}"
        shutil.rmtree(lib, ignore_errors=True)
        t = time.perf_counter()
        out = extract_library(root, shapes, lib, min_quality="all", cfg=cfg, progress=False)
        te = time.perf_counter() - t
        rows = evaluate(lib, scenes, cars, own, root)
        res[name] = (rows, out)
        print(
            f"{name}: {len(out.entries)} meshes extracted in {te:.1f} s ({te / max(len(out.entries), 1):.2f} s per car,"
            f" 1 worker), {len(rows)} views drawn in {time.perf_counter() - t - te:.0f} s"
        )

    print(
        "\nNovel views of the extracted meshes against the true models (pooled over meshes; PSNR in dB inside the"
        " true car's mask; contamination = drawn source-image texels that are not the car's own pixels)"
    )
    names = list(res)
    print(f"{'view':32s} " + " ".join(f"{n[:26] + ' PSNR':>32s} {'contam.':>8s} {'mip-c.':>7s}" for n in names))

    def line(label, sel):
        cells = []
        for n in names:
            rs = [r for r in res[n][0] if sel(r)]
            cells.append(f"{_psnr(rs):32.2f} {100 * _cont(rs):7.2f}% {100 * _mcont(rs):6.2f}%")
        print(f"{label:32s} " + " ".join(cells))

    for yaw in YAWS_DEG:
        line(f"turned {yaw:+d} deg, same distance", lambda r, y=yaw: r["yaw"] == y and r["scale"] == 1.0)
    for a in sorted({abs(y) for y in YAWS_DEG}):
        line(f"turned +-{a} deg, same distance", lambda r, a=a: abs(r["yaw"]) == a and r["scale"] == 1.0)
    for f in RAY_SCALES[1:]:
        line(f"along the ray x{f}, +-5/10 deg", lambda r, f=f: r["scale"] == f)
    for role in ("target", "front", "beside"):
        line(f"{role} cars, all views", lambda r, ro=role: r["role"] == ro)
    line("CC0 cars, all views", lambda r: r["car"].startswith("quaternius"))
    line("CAD shells, all views", lambda r: r["car"].startswith("shell"))
    line("all", lambda r: True)
    for n in names:
        (pf, nf), (pt, nt) = _psnr_part(res[n][0], "fill"), _psnr_part(res[n][0], "tex")
        print(f"  {n}: drawn from image texels {pt:.2f} dB ({nt} px), from the fill palette {pf:.2f} dB ({nf} px)")
    print(
        "\nper mesh (all views): PSNR before -> after, contamination before -> after, the index's estimate before "
        "-> after"
    )
    from scipy.stats import spearmanr

    by = {n: {} for n in names}
    for n in names:
        for r in res[n][0]:
            by[n].setdefault(r["mesh"], []).append(r)
    for m in by[names[0]]:
        a, b = by[names[0]][m], by[names[1]].get(m, [])
        if not b:
            continue
        print(
            f"  {m} {a[0]['car']:22s} {a[0]['role']:6s} {_psnr(a):6.2f} -> {_psnr(b):6.2f} dB   "
            f"{100 * _cont(a):5.2f}% -> {100 * _cont(b):5.2f}%   est {a[0]['est']:.2f} -> {b[0]['est']:.2f}  "
            f"quality {b[0]['score']:.2f}"
        )
    est = [by[n][m][0]["est"] for n in names for m in by[n]]
    meas = [_cont(by[n][m]) for n in names for m in by[n]]
    rho = spearmanr(est, meas)[0]
    print(
        f"index contamination estimate vs measured contamination, both selections: Spearman {rho:.2f} "
        f"over {len(est)} meshes"
    )
    if args.atlas_figure:
        _atlas_figure(Path(args.atlas_figure), CACHE / "LIB_2", CACHE / "LIB_1", scenes)
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
