"""extract-meshes on the bundled KITTI frames: how well each textured mesh reproduces its car, and speed.

1. ``annotate-shapes`` fits every car of the bundled frames (resumable: a second run reuses
   the SHAPES.jsonl in ``--work``), then ``extract-meshes`` builds the library (timed, fresh).
2. Every GLB is loaded back with trimesh and re-rendered at its source pose with
   ``augkit.render`` (pyrender; the CPU raster where no GL backend works).
3. Scores inside the car's visible mask: PSNR of the render against ``image_2`` and the
   silhouette IoU, against (a) annotate-shapes' LIDAR + GrabCut mask of the car (an independent
   segmentation) and (b) the mesh's own visible silhouette (the texture's own pixels).
4. Baseline, side by side: the paper's "simple mesh texturing" taken literally, one colour per
   vertex (front-facing, depth-tested vertices take their pixel, the rest their mirrored
   vertex's colour, else grey), drawn the same way.
5. The quality figures of every index record and the verdict of render's default gate
   (``--min-mesh-quality 0.5``, ``augkit.formats.quality``) with its reasons. ``--legacy``: the
   whole run with format 1's texel selection (the code before the clean-pixel rule).

The source-pose PSNR measures that the UVs are right; since the clean-pixel rule the texture no
longer copies the outline's background, so it is lower there (``bench_texture_novel.py``
measures what augmentation draws: novel views against a known answer).

    .venv/bin/python bench/bench_meshes.py [--work DIR] [--sheet docs/meshes_contact_sheet.png] [--legacy]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np


def _reference_masks(frame):
    """{label_index: visible mask} from annotate-shapes' mask derivation (LIDAR + GrabCut), or {}."""
    try:
        from augkit.annotate.instances import extract_instances
        from augkit.annotate.pipeline import AnnotateConfig, frame_masks
    except ImportError:
        return {}
    cfg = AnnotateConfig()
    labels = frame.labels
    real = [i for i in range(len(labels)) if labels.type[i] != "DontCare"]
    ev = extract_instances(frame.points_velo, frame.calib, labels, frame.image_size, real, cfg.extract)
    masks, _ = frame_masks(frame, ev, cfg, None)
    return {k: m for k, (m, src) in masks.items() if m is not None}


def _gl_render_fn():
    try:
        import trimesh

        from augkit.render import T_from_box, get_renderer
    except Exception as e:  # noqa: BLE001 - any GL failure means: use the CPU raster
        print(f"(augkit.render unavailable: {e}; CPU raster used)")
        return None, "cpu raster"

    def fn(mesh, box, P2, image_size):
        V, F, uv, tex = mesh
        from PIL import Image

        mat = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(tex))
        tm = trimesh.Trimesh(V, F, visual=trimesh.visual.TextureVisuals(uv=uv, material=mat), process=False)
        L = get_renderer(*image_size).render([(tm, T_from_box(box))], P2)
        return L.color, L.depth.astype(np.float64)

    return fn, "pyrender (augkit.render)"


def _vertex_colour_baseline(V, F, box, image, P2, occ, cfg):
    """The paper's per-vertex projective colouring + mirroring; returns (V, 3) float colours."""
    from scipy.spatial import cKDTree

    from augkit.geometry import project, yaw_to_matrix
    from augkit.texture.raster import rasterize, window_of
    from augkit.texture.texturing import camera_centre, face_normals, object_to_camera

    H, W = image.shape[:2]
    vc = object_to_camera(V, box)
    uv, d = project(vc, P2)
    ras = rasterize(uv, d, F, window_of(uv, (W, H), 1))
    fn = face_normals(V, F)
    vn = np.zeros_like(V)
    for i in range(3):
        np.add.at(vn, F[:, i], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    ray = camera_centre(P2) - vc
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    front = ((vn @ yaw_to_matrix(box[6]).T) * ray).sum(1) > 0
    z = ras.sample(uv)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
    c = np.clip(np.rint(uv).astype(np.int64), 0, [W - 1, H - 1])
    seen = (
        front
        & inside
        & (np.abs(d - z) < cfg.self_tol_m + cfg.self_tol_rel * d)
        & (occ[c[:, 1], c[:, 0]] > d - cfg.occluder_margin_m)
    )
    col = np.tile(np.asarray(cfg.neutral_rgb, np.float64), (len(V), 1))
    col[seen] = image[c[seen, 1], c[seen, 0]]
    if seen.any():
        tree = cKDTree(V[seen])
        dist, j = tree.query(V[~seen] * [1, 1, -1])
        ok = dist < 0.05
        idx = np.flatnonzero(~seen)[ok]
        col[idx] = col[np.flatnonzero(seen)[j[ok]]]
    return col


def _render_vertex_colours(V, F, col, box, P2, image_size):
    from augkit.geometry import project
    from augkit.texture.raster import rasterize
    from augkit.texture.texturing import object_to_camera

    W, H = image_size
    uv, d = project(object_to_camera(V, box), P2)
    ras = rasterize(uv, d, F, (0, 0, W, H))
    rgb = np.zeros((H, W, 3), np.uint8)
    m = ras.mask
    rgb[m] = np.clip(np.rint((ras.bary[m][:, :, None] * col[F[ras.face[m]]]).sum(1)), 0, 255).astype(np.uint8)
    return rgb, m


def _before_after(root, shapes, lib, work, stem, png):
    """Mesh ``stem`` textured by the legacy selection (top row) and by this run's (bottom row)."""
    import cv2

    from augkit.kitti import load_frame
    from augkit.texture import TextureConfig, extract_library, read_index
    from augkit.texture.cpu_render import render_textured
    from augkit.texture.glb import read_glb

    old = work / "MESHLIB_legacy"
    shutil.rmtree(old, ignore_errors=True)
    extract_library(root, shapes, old, min_quality="all", cfg=TextureConfig.legacy(), progress=False)
    fid, k = stem.split("_")
    k = int(k)
    f = load_frame(root, fid)
    x1, y1, x2, y2 = f.labels.bbox[k]
    win = (
        max(0, int(x1) - 30),
        max(0, int(y1) - 12),
        min(f.image_size[0], int(x2) + 30),
        min(f.image_size[1], int(y2) + 12),
    )
    rows = []
    for d in (old, lib):
        e = next(e for e in read_index(d) if e["frame"] == fid and e["label_index"] == k)
        mesh = read_glb(d / e["file"])
        tiles = [f.image[win[1] : win[3], win[0] : win[2]]]
        for dyaw in (0.0, -0.35, 0.35, np.pi):
            b = np.asarray(e["box"], float).copy()
            b[6] += dyaw
            rgb, ras = render_textured(*mesh, b, f.calib.P2, f.image_size, window=win)
            rgb[~ras.mask] = 90
            tiles.append(rgb)
        rows.append(np.concatenate(sum(([t, np.full((t.shape[0], 2, 3), 255, np.uint8)] for t in tiles), [])[:-1], 1))
    img = np.concatenate([rows[0], np.full((2, rows[0].shape[1], 3), 255, np.uint8), rows[1]], 0)
    img = cv2.resize(img, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(png), np.ascontiguousarray(img[:, :, ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"{png}: mesh {stem}, top: legacy selection, bottom: clean pixels ({Path(png).stat().st_size / 1e3:.0f} kB)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default="/tmp/augkit_bench_meshes", help="work folder (SHAPES.jsonl is kept for reruns)")
    ap.add_argument(
        "--sheet", default=None, help="write the contact sheet PNG here (e.g. docs/meshes_contact_sheet.png)"
    )
    ap.add_argument("--frames", default="000000,000001,000002,000004,000008")
    ap.add_argument(
        "--before-after",
        default=None,
        metavar="PNG",
        help="also build the library with the legacy selection and draw mesh --mesh from both (crop, "
        "source pose, turned -20 / +20 deg, turned 180 deg; 3x nearest) into PNG",
    )
    ap.add_argument("--mesh", default="000008_4", help="the mesh of --before-after")
    ap.add_argument(
        "--legacy",
        action="store_true",
        help="the texel selection of library format 1 (TextureConfig.legacy()) instead of the clean one",
    )
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(2)
    from augkit.annotate.pipeline import annotate_frames
    from augkit.kitti import load_frame
    from augkit.resources import bundled_kitti_root
    from augkit.texture import TextureConfig, extract_library, read_index
    from augkit.texture.glb import read_glb
    from augkit.texture.quality import psnr, reproduce_frame
    from augkit.texture.visibility import object_rasters, occluder_map

    root = bundled_kitti_root()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    shapes = work / "SHAPES.jsonl"
    frames = args.frames.split(",")
    # SHAPES.jsonl of an earlier run is reused only when it was made with the same space.
    import hashlib

    from augkit.formats.shapes import read_shapes
    from augkit.resources import bundled_space_path

    if shapes.exists():
        want = hashlib.sha256(bundled_space_path().read_bytes()).hexdigest()[:16]
        first = shapes.read_text().split("\n", 1)[0]
        if want not in first:
            shapes.unlink()
    t0 = time.perf_counter()
    annotate_frames(root, frames, shapes, progress=True)
    t_ann = time.perf_counter() - t0
    lib = work / "MESHLIB"
    shutil.rmtree(lib, ignore_errors=True)
    t0 = time.perf_counter()
    cfg = TextureConfig.legacy() if args.legacy else TextureConfig()
    res = extract_library(root, shapes, lib, min_quality="all", cfg=cfg, progress=True)
    t_lib = time.perf_counter() - t0
    n = len(res.entries)
    sizes = [(lib / e["file"]).stat().st_size for e in res.entries]
    print(
        f"\nannotate-shapes {t_ann:.1f} s (0 when reused); extract-meshes {n} meshes in {t_lib:.2f} s "
        f"({t_lib / max(n, 1) * 1000:.0f} ms / mesh incl. process start-up and decoding); "
        f"GLB {np.mean(sizes) / 1e3:.0f} kB on average"
    )

    render_fn, render_name = _gl_render_fn()
    rows = []
    idx = read_index(lib)
    by_frame: dict[str, list[dict]] = {}
    for e in idx:
        by_frame.setdefault(e["frame"], []).append(e)
    recs = {r.key: r.raw for r in read_shapes(shapes)}
    all_refs = {}
    for fid, es in by_frame.items():
        frame = load_frame(root, fid)
        refs = _reference_masks(frame)
        all_refs.update({(fid, k): m for k, m in refs.items()})
        given = reproduce_frame(es, lib, frame, ref_masks=refs, render_fn=render_fn)
        own = reproduce_frame(es, lib, frame, render_fn=render_fn)
        meshes = {e["label_index"]: read_glb(lib / e["file"]) for e in es}
        rasters = object_rasters(frame.labels, {k: m[:2] for k, m in meshes.items()}, frame.calib.P2, frame.image_size)
        pts = frame.calib.velo_to_rect(frame.points_velo[:, :3]) if frame.points_velo is not None else None
        for e, g, o in zip(es, given, own):
            k = e["label_index"]
            box = np.asarray(e["box"])
            # Baseline on the same mesh geometry, with the same occluders.
            occ = occluder_map(k, rasters, box, pts, frame.calib.P2, frame.image_size)
            V, F = meshes[k][:2]
            col = _vertex_colour_baseline(V, F, box, frame.image, frame.calib.P2, occ, cfg)
            b_rgb, b_m = _render_vertex_colours(V, F, col, box, frame.calib.P2, frame.image_size)
            sel = o["mask"] & b_m
            rows.append(
                {
                    "mesh": f"{fid}_{k}",
                    "dist": e["distance_m"],
                    "quality": recs[(fid, k)]["quality"]["ok"],
                    "psnr_self": o["psnr_db"],
                    "iou_self": o["iou"],
                    "px": o["n_px"],
                    "psnr_ref": g["psnr_db"] if g["reference"] == "given" else float("nan"),
                    "iou_ref": g["iou"] if g["reference"] == "given" else float("nan"),
                    "px_ref": g["n_px"] if g["reference"] == "given" else 0,
                    "psnr_base": psnr(b_rgb[sel], frame.image[sel]),
                    "cov": e["coverage"],
                }
            )
    print(
        f"\nre-rendered with {render_name}; PSNR in dB inside the visible mask; 'own' = the mesh's own visible "
        "silhouette, 'annot' = annotate-shapes' LIDAR+GrabCut mask (independent); baseline = one colour per vertex"
    )
    hdr = (
        f"{'mesh':10s} {'dist m':>6s} {'ok':>3s} {'px':>6s} {'PSNR own':>8s} {'IoU own':>7s} {'PSNR annot':>10s} "
        f"{'IoU annot':>9s} {'PSNR vtx':>8s} {'seen/mirr/fill %':>16s}"
    )
    print(hdr)
    for r in rows:
        c = r["cov"]
        print(
            f"{r['mesh']:10s} {r['dist']:6.1f} {'y' if r['quality'] else 'n':>3s} {r['px']:6d} {r['psnr_self']:8.1f} "
            f"{r['iou_self']:7.3f} {r['psnr_ref']:10.1f} {r['iou_ref']:9.3f} {r['psnr_base']:8.1f} "
            f"{100 * c['seen']:5.0f}/{100 * c['mirrored']:3.0f}/{100 * c['filled']:3.0f}"
        )
    cap = 99.0  # a mesh that reproduces its pixels exactly has PSNR inf: capped for the mean

    def mean(k):
        return float(np.nanmean([min(r[k], cap) for r in rows]))

    def pooled(k, n="px"):
        # PSNR of all compared pixels together (large cars weigh by their pixels).
        mse = [(255.0**2 / 10 ** (r[k] / 10), r[n]) for r in rows if not np.isnan(r[k])]
        tot = sum(m * c for m, c in mse) / max(sum(c for _, c in mse), 1)
        return float("inf") if tot == 0 else float(10 * np.log10(255.0**2 / tot))

    cov = lambda k: 100 * np.mean([r["cov"][k] for r in rows])  # noqa: E731
    print(
        f"{'mean':10s} {'':6s} {'':3s} {'':6s} {mean('psnr_self'):8.1f} {mean('iou_self'):7.3f} "
        f"{mean('psnr_ref'):10.1f} {mean('iou_ref'):9.3f} {mean('psnr_base'):8.1f} "
        f"{cov('seen'):5.0f}/{cov('mirrored'):3.0f}/{cov('filled'):3.0f}   (PSNR inf counted as {cap:.0f})"
    )
    print(
        f"{'pooled':10s} {'':6s} {'':3s} {sum(r['px'] for r in rows):6d} {pooled('psnr_self'):8.1f} {'':7s} "
        f"{pooled('psnr_ref', 'px_ref'):10.1f} {'':9s} {pooled('psnr_base'):8.1f}   (all pixels of all meshes together)"
    )
    print(
        f"image-resolution texture vs per-vertex colours (same mesh, same mask): "
        f"{pooled('psnr_self') - pooled('psnr_base'):+.1f} dB pooled, {mean('psnr_self') - mean('psnr_base'):+.1f} "
        "dB mean"
    )

    # The quality figures of the index and render's default gate on them.
    from augkit.formats.quality import DEFAULT_GATE, reasons

    print(
        f"\nquality figures (index.jsonl) and render's default gate --min-mesh-quality {DEFAULT_GATE} "
        f"(selection: {cfg.selection}; annotate-shapes ok = the records extract-meshes takes by default)"
    )
    print(
        f"{'mesh':10s} {'ok':>3s} {'px/m':>6s} {'h px':>5s} {'trunc':>5s} {'occl':>5s} {'filled':>6s} {'contam':>6s} "
        f"{'maskIoU':>7s} {'pts cm':>6s} {'score':>5s}  verdict"
    )
    n_out = n_ok_out = n_ok = 0
    for e in idx:
        q = e["quality"]["score"]
        ok = recs[(e["frame"], e["label_index"])]["quality"]["ok"]
        fit = e["fit"]
        why = reasons(e, DEFAULT_GATE)
        n_out += q < DEFAULT_GATE
        n_ok += ok
        n_ok_out += ok and q < DEFAULT_GATE
        iou = "-" if fit["mask_iou"] is None else f"{fit['mask_iou']:.2f}"
        pts = "-" if fit["points_to_surface_m"] is None else f"{100 * fit['points_to_surface_m']:.1f}"
        print(
            f"{e['frame']}_{e['label_index']:<3d} {'y' if ok else 'n':>3s} {e['texels_per_m']:6.1f} "
            f"{e['height_px']:5.0f} "
            f"{e['truncation']:5.2f} {e['occluded']:5.2f} {e['coverage']['filled']:6.2f} {e['contamination']:6.2f} "
            f"{iou:>7s} {pts:>6s} {q:5.2f}  {'excluded: ' + why if why else 'drawn'}"
        )
    print(
        f"the default gate excludes {n_out} of {len(idx)} meshes ({n_ok_out} of the {n_ok} that annotate-shapes "
        f"marked ok)"
    )

    # Where the time goes, per car, on the busiest frame (in-process: no start-up).
    from augkit.shape.space import ShapeSpace
    from augkit.texture import texture_mesh
    from augkit.texture.glb import glb_bytes

    space = ShapeSpace.load()
    frame = load_frame(root, "000008")
    es = by_frame.get("000008", [])
    t = {
        "decode + marching cubes": 0.0,
        "occluder depth (objects + LIDAR)": 0.0,
        "texture_mesh": 0.0,
        "GLB encode": 0.0,
    }
    reps = 3
    t_other = 0.0
    for _ in range(reps):
        t0 = time.perf_counter()
        meshes = {}
        for e in es:
            m = space.decode_mesh(np.asarray(e["latent"]), e["dims_lhw"])
            meshes[e["label_index"]] = (np.asarray(m.vertices), np.asarray(m.faces))
        t1 = time.perf_counter()
        rasters = object_rasters(frame.labels, meshes, frame.calib.P2, frame.image_size)
        pts = frame.calib.velo_to_rect(frame.points_velo[:, :3])
        occs = {
            k: occluder_map(k, rasters, np.asarray(e["box"]), pts, frame.calib.P2, frame.image_size)
            for k, e in zip(meshes, es)
        }
        t2 = time.perf_counter()
        tms = [
            texture_mesh(*meshes[k], np.asarray(e["box"]), frame.image, frame.calib.P2, occluder_depth=occs[k], cfg=cfg)
            for k, e in zip(meshes, es)
        ]
        t3 = time.perf_counter()
        for tm in tms:
            glb_bytes(tm)
        t4 = time.perf_counter()
        for key, dt in zip(t, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            t[key] += dt
        # The other selection in the same loop (the machine's load changes between runs).
        other = TextureConfig() if cfg.selection == "legacy" else TextureConfig.legacy()
        t5 = time.perf_counter()
        for k, e in zip(meshes, es):
            texture_mesh(
                *meshes[k], np.asarray(e["box"]), frame.image, frame.calib.P2, occluder_depth=occs[k], cfg=other
            )
        t_other += time.perf_counter() - t5
    if es:
        # Which pixels carry the error: the re-render's pixels split by their triangle's source.
        from augkit.texture import FILLED, MIRRORED, SEEN
        from augkit.texture.cpu_render import render_textured

        split = {SEEN: [], MIRRORED: [], FILLED: []}
        for (k, e), tm in zip(zip(meshes, es), tms):
            rgb, ras = render_textured(
                tm.vertices, tm.faces, tm.uv, tm.texture, np.asarray(e["box"]), frame.calib.P2, frame.image_size
            )
            x0, y0, x1, y1 = ras.window
            vis = ras.mask & (occs[k][y0:y1, x0:x1] > ras.depth - cfg.occluder_margin_m)
            src = tm.face_source[np.maximum(ras.face, 0)]
            for s_ in split:
                m = vis & (src == s_)
                split[s_].append((rgb[m], frame.image[y0:y1, x0:x1][m]))
        names = {SEEN: "seen", MIRRORED: "mirrored", FILLED: "filled"}
        parts = []
        for s_, lst in split.items():
            a = np.concatenate([x for x, _ in lst]) if lst else np.zeros((0, 3))
            b = np.concatenate([y for _, y in lst]) if lst else np.zeros((0, 3))
            parts.append(f"{names[s_]} {psnr(a, b):.1f} dB ({len(a)} px)")
        print(
            "frame 000008, visible pixels of the re-render (CPU raster) by the source of their triangle: "
            + ", ".join(parts)
        )
        per = {k: v / reps / len(es) * 1000 for k, v in t.items()}
        print(
            f"\nper car on frame 000008 ({len(es)} cars, {len(es[0]['latent'])}-D latents, "
            f"~{np.mean([e['n_faces'] for e in es]):.0f} faces): "
            + ", ".join(f"{k} {v:.0f} ms" for k, v in per.items())
            + f"; total {sum(per.values()):.0f} ms; texture_mesh with the {other.selection} selection in the same "
            f"loop {t_other / reps / len(es) * 1000:.0f} ms"
        )

    if args.before_after:
        _before_after(root, shapes, lib, work, args.mesh, args.before_after)
    if args.sheet:
        from augkit.texture import contact_sheet

        t0 = time.perf_counter()
        contact_sheet(lib, root, args.sheet, ref_masks=all_refs)
        print(
            f"contact sheet {args.sheet} ({Path(args.sheet).stat().st_size / 1e3:.0f} kB) in "
            f"{time.perf_counter() - t0:.1f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
