"""Known-answer benchmark of annotate-shapes, and its speed.

Cars whose true shape is known but that the benchmark's shape space never saw:

* the space is built (``augkit.shape.space.build_space``, the current default autoencoder
  config but one thread, batch 16, 700 steps) from the bundled assets **minus** three CC0 Quaternius cars;
* the test cars are those three CC0 cars and nine parametric cars drawn with another seed
  than the bundled family's (so none of them is in the space).

They are placed at KITTI-like poses on a ground plane under a real KITTI calib (frame
000008), three per scene, scanned by a simulated HDL-64E (``augkit.lab.lidar_sim``: 64 beams
from +2 to -24.9 deg, 0.18 deg azimuth step, 1.73 m above the ground, 2 cm range noise)
and rendered to visible instance masks (``mask_2`` format) and a shaded image. The scenes
are written as a KITTI root and annotated with :func:`augkit.annotate.annotate_frames`
exactly as a user would (given masks).

Per car and on average: chamfer-L1 (m, symmetric mean surface distance, meshes at the true
box size) and volumetric IoU (on the space's grid) of the fit against the truth, beside the
overall median, the best single median (an oracle pick per car), the label box as a shape,
the encoder oracle (the true TSDF encoded and decoded) and the resolution ceiling (the true
TSDF meshed). Fits: LIDAR + mask (the default), LIDAR-only, mask-only, and with
``--refine``. Speed: seconds per instance (the records' ``seconds``) and decodes.

Everything derived is cached under ``out/bench_cache/annotate/`` (TSDFs, the space, the
scenes), keyed by the code that made it.

With ``--set apollo`` (when ``../shared`` has them) the test cars are 12 ApolloScape CAD cars
left out of a space built from the other 55 (the set-up of the issue's prototype).

Usage: ``python bench/bench_annotate.py [--set bundled|apollo] [--workers 1] [--no-cache] [--sweep] [--quick]
[--try FIELD=VALUE,...] | --real [--space SPACE]``
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

CACHE = REPO / "out" / "bench_cache" / "annotate"
HELD_OUT_CC0 = ("quaternius_NormalCar2", "quaternius_SUV", "quaternius_Taxi")
TEST_PARAMETRIC_SEED = 7
TEST_PARAMETRIC = (
    ("small_car", 0),
    ("small_car", 1),
    ("car", 0),
    ("car", 1),
    ("car", 2),
    ("large_car", 0),
    ("large_car", 1),
    ("suv", 0),
    ("suv", 1),
)
CALIB_FRAME = "000008"
CARS_PER_SCENE = 3
CHAMFER_POINTS = 3000


def _code_hash(*rel) -> str:
    h = hashlib.sha1()
    for r in rel:
        h.update((REPO / r).read_bytes())
    return h.hexdigest()[:10]


# --------------------------------------------------------------------------------------
# Assets, TSDFs, the benchmark's space
# --------------------------------------------------------------------------------------
def apollo_split():
    """ApolloScape CAD cars (``../shared``; research use, never written outside the cache):
    (55 training records, 12 held-out records), a fixed split; ([], []) when absent."""
    from augkit.shape import assets

    recs = sorted(assets.apolloscape_manifest(), key=lambda r: r.name)
    test = recs[2::5][:12]
    names = {r.name for r in test}
    return [r for r in recs if r.name not in names], test


def test_assets(which: str = "bundled"):
    """[(AssetRecord, canonical mesh)] of the 12 test cars of a set."""
    if which == "apollo":
        from augkit.shape import assets

        return [(r, assets.load_asset(r)) for r in apollo_split()[1]]
    from augkit.shape import assets
    from augkit.shape.parametric import parametric_asset

    recs = {r.name: r for r in assets.bundled_manifest()}
    out = [(recs[n], assets.load_asset(recs[n])) for n in HELD_OUT_CC0]
    for cls, i in TEST_PARAMETRIC:
        rec, mesh = parametric_asset(cls, i, TEST_PARAMETRIC_SEED)
        rec = type(rec)(**{**rec.__dict__, "name": f"{rec.name}_seed{TEST_PARAMETRIC_SEED}"})
        out.append((rec, mesh))
    return out


def tsdf_cached(rec, mesh, grid, use_cache: bool) -> np.ndarray:
    from augkit.shape.tsdf import mesh_to_tsdf

    key = hashlib.sha1(f"{rec}|{grid}".encode() + (REPO / "augkit/shape/tsdf.py").read_bytes()).hexdigest()[:12]
    p = CACHE / "tsdf" / f"{rec.name}_{key}.npy"
    if use_cache and p.is_file():
        return np.load(p)
    t = mesh_to_tsdf(mesh, grid, np.asarray(rec.dims_lhw, dtype=np.float64))
    p.parent.mkdir(parents=True, exist_ok=True)
    np.save(p, t)
    return t


def bench_space(use_cache: bool, which: str = "bundled"):
    """The space built without the test cars (cached): the bundled assets minus the held-out
    CC0 cars, or (``which="apollo"``) the 55 training ApolloScape cars only."""
    from augkit.shape import assets
    from augkit.shape.ae_config import AutoencoderConfig
    from augkit.shape.grid import GridSpec
    from augkit.shape.space import ShapeSpace, build_space

    # The default autoencoder, trained with one thread (much faster than two on a shared
    # 2-core machine), mini-batches of 16 and 700 steps: ~10 min once, then cached.
    grid = GridSpec()
    cfg = replace(AutoencoderConfig(), threads=1, batch_size=16, steps=700)
    if which == "apollo":
        recs = apollo_split()[0]
    else:
        recs = [r for r in assets.bundled_manifest() if r.name not in HELD_OUT_CC0]
    # Keyed by the assets, grid and config; a cached space the current code cannot decode is rebuilt.
    key = hashlib.sha1(
        f"{[r.name for r in recs]}|{grid}|{cfg}|{_code_hash('augkit/shape/parametric.py')}".encode()
    ).hexdigest()[:12]
    path = CACHE / f"space_{key}.npz"
    if use_cache and path.is_file():
        try:
            sp = ShapeSpace.load(path)
            sp.decode_tsdf(sp.medians["all"])
            return path, sp, 0.0
        except Exception as e:  # noqa: BLE001 — any failure means: rebuild
            print(f"cached space unusable ({type(e).__name__}: {e}); rebuilding", flush=True)
    print(f"building the benchmark space from {len(recs)} assets (cached afterwards) ...", flush=True)
    t0 = time.perf_counter()
    tsdfs = np.stack([tsdf_cached(r, assets.load_asset(r), grid, use_cache) for r in recs])
    space = build_space(
        tsdfs,
        [r.name for r in recs],
        [r.car_class for r in recs],
        [r.dims_lhw for r in recs],
        grid,
        cfg,
        seed=0,
        progress=True,
    )
    space.save(path)
    return path, ShapeSpace.load(path), time.perf_counter() - t0


# --------------------------------------------------------------------------------------
# Scenes
# --------------------------------------------------------------------------------------
def _place(mesh, box):
    from augkit.geometry import yaw_to_matrix

    m = mesh.copy()
    m.vertices = np.asarray(mesh.vertices) @ yaw_to_matrix(box[6]).T + box[:3]
    return m


def make_scenes(cars, out_root: Path, seed: int = 0):
    """Write the KITTI root of the scenes; returns [(frame_id, [(label_index, car index)])]."""
    import cv2

    from augkit.geometry import bev_iou
    from augkit.kitti import Labels, load_frame, write_label, write_mask, write_velodyne
    from augkit.kitti.calib import write_calib
    from augkit.lab.lidar_sim import Hdl64e, render, scan
    from augkit.resources import bundled_kitti_root

    rng = np.random.default_rng(seed)
    ref = load_frame(bundled_kitti_root(), CALIB_FRAME)
    calib = ref.calib
    W, H = ref.image_size
    origin = calib.velo_to_rect(np.zeros((1, 3)))[0]
    ground_y = origin[1] + Hdl64e().mount_height_m
    tr = out_root / "training"
    if tr.exists():
        shutil.rmtree(tr)
    scenes = []
    for s in range(0, len(cars), CARS_PER_SCENE):
        idx = list(range(s, min(s + CARS_PER_SCENE, len(cars))))
        boxes = []
        thirds = rng.permutation(3)  # each car in its own third of the view: some overlap, not a queue
        for j, ci in enumerate(idx):
            rec = cars[ci][0]
            l, h, w = rec.dims_lhw
            for _ in range(200):
                z = rng.uniform(*[(6, 12), (12, 22), (20, 32)][j % 3])
                x = rng.uniform(-0.36 + 0.24 * thirds[j], -0.36 + 0.24 * (thirds[j] + 1)) * z
                ry = (
                    rng.choice([np.pi / 2, -np.pi / 2]) + rng.normal(0, 0.15)
                    if rng.random() < 0.5
                    else rng.uniform(-np.pi, np.pi)
                )
                ry = float((ry + np.pi) % (2 * np.pi) - np.pi)
                b = np.array([x, ground_y, z, h, w, l, ry])
                grown = b.copy()
                grown[3:6] += 0.8
                if not boxes or bev_iou(grown[None], np.array(boxes) + [0, 0, 0, 0.8, 0.8, 0.8, 0]).max() == 0:
                    boxes.append(b)
                    break
            else:
                raise RuntimeError("could not place a car")
        boxes = np.array(boxes)
        meshes = [_place(cars[ci][1], b) for ci, b in zip(idx, boxes)]
        fid = f"{len(scenes):06d}"
        pts, hid = scan(meshes, calib, ground_y, rng)
        depth, obj, shade = render(meshes, calib.P2, (W, H), ground_y)
        # Shaded image: sky, road, cars lit by |cos|; a little texture noise for GrabCut-free use.
        img = np.zeros((H, W, 3), np.float64)
        img[:] = (150, 170, 200)
        road = (obj < 0) & np.isfinite(depth)
        img[road] = (90, 90, 95)
        car = obj >= 0
        base = np.array([[200, 60, 50], [60, 120, 200], [220, 210, 80]], np.float64)
        img[car] = base[obj[car] % 3] * (0.35 + 0.65 * shade[car, None])
        img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
        # Labels: 2D box = the full projected silhouette (mask of each car rendered alone).
        bb, trunc, occl = [], [], []
        for m in meshes:
            _, o1, _ = render([m], calib.P2, (W, H))
            ys, xs = np.nonzero(o1 >= 0)
            bb.append([xs.min(), ys.min(), xs.max(), ys.max()])
            full = (o1 >= 0).sum()
            vis = (obj == len(bb) - 1).sum()
            occl.append(0 if vis > 0.8 * full else 1 if vis > 0.5 * full else 2)
            trunc.append(0.0)
        n = len(meshes)
        alpha = boxes[:, 6] - np.arctan2(boxes[:, 0], boxes[:, 2])
        labels = Labels(
            np.array(["Car"] * n),
            np.array(trunc),
            np.array(occl),
            alpha,
            np.array(bb, np.float64),
            boxes[:, 3:6].copy(),
            boxes[:, :3].copy(),
            boxes[:, 6].copy(),
        )
        write_label(tr / "label_2" / f"{fid}.txt", labels)
        write_calib(tr / "calib" / f"{fid}.txt", calib)
        write_velodyne(tr / "velodyne" / f"{fid}.bin", pts)
        (tr / "image_2").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(tr / "image_2" / f"{fid}.png"), img[:, :, ::-1])
        write_mask(tr / "mask_2" / f"{fid}.png", np.where(obj >= 0, obj + 1, 0).astype(np.int32))
        # The labels as written (2 decimals) are what the fit sees; read them back.
        scenes.append((fid, list(enumerate(idx))))
    return scenes


# --------------------------------------------------------------------------------------
# Measures
# --------------------------------------------------------------------------------------
def box_mesh(dims):
    import trimesh

    l, h, w = dims
    m = trimesh.creation.box(extents=(l, h, w))
    m.apply_translation((0, -h / 2, 0))
    return m


def box_tsdf(grid):
    n = grid.points().reshape(*grid.shape, 3)
    inside = (np.abs(n) <= 0.5).all(-1)
    return np.where(inside, -1.0, 1.0).astype(np.float32)


def shape_scores(space, latent, true_mesh, true_tsdf, dims):
    from augkit.shape.mesh import chamfer_distance, tsdf_iou, tsdf_to_mesh

    t = space.decode_tsdf(latent)[0]
    return chamfer_distance(tsdf_to_mesh(t, space.grid, dims), true_mesh, CHAMFER_POINTS), tsdf_iou(t, true_tsdf)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--sweep", action="store_true", help="also sweep the objective's weights (slow)")
    ap.add_argument("--quick", action="store_true", help="only the default fit (no LIDAR-only / mask-only / refine)")
    ap.add_argument(
        "--try",
        dest="tries",
        action="append",
        default=[],
        help="extra fit variant as FIELD=VALUE[,FIELD=VALUE] of FitConfig (repeatable)",
    )
    ap.add_argument(
        "--real",
        action="store_true",
        help="instead: the bundled real frames with --space (default: the bundled space), the README "
        "table and the docs/ previews",
    )
    ap.add_argument("--space", default=None, help="shape space for --real")
    ap.add_argument(
        "--set",
        dest="which",
        choices=("bundled", "apollo"),
        default="bundled",
        help="test cars: 3 CC0 + 9 parametric left out of a bundled-asset space (default), or 12 "
        "ApolloScape CAD cars left out of a space of the other 55 (needs ../shared)",
    )
    args = ap.parse_args()
    use_cache = not args.no_cache
    if args.real:
        real_frames(args.space, args.workers)
        return real_frames_held_out(args.space, args.workers)

    from augkit.annotate import AnnotateConfig, annotate_frames
    from augkit.annotate.pipeline import with_weights
    from augkit.kitti import read_label
    from augkit.shape.mesh import chamfer_distance, tsdf_iou, tsdf_to_mesh

    t0 = time.perf_counter()
    space_path, space, t_build = bench_space(use_cache, args.which)
    cars = test_assets(args.which)
    if not cars:
        print("no ApolloScape models under ../shared: nothing to do")
        return
    true_tsdf = [tsdf_cached(r, m, space.grid, use_cache) for r, m in cars]
    root = CACHE / ("scenes" if args.which == "bundled" else f"scenes_{args.which}")
    import inspect

    key = (
        _code_hash("augkit/lab/lidar_sim.py")
        + hashlib.sha1(inspect.getsource(make_scenes).encode()).hexdigest()[:10]
        + str([(r.name, r.dims_lhw) for r, _ in cars])
    )
    stamp = root / "scenes.json"
    if use_cache and stamp.is_file() and json.loads(stamp.read_text())["key"] == key:
        scenes = [(f, [tuple(p) for p in pairs]) for f, pairs in json.loads(stamp.read_text())["scenes"]]
    else:
        scenes = make_scenes(cars, root)
        stamp.write_text(json.dumps({"key": key, "scenes": scenes}))
    print(
        f"space {space_path.name} ({len(space.names)} assets, built in {t_build:.0f} s); "
        f"{len(cars)} unseen test cars in {len(scenes)} scenes; setup {time.perf_counter() - t0:.0f} s",
        flush=True,
    )

    # Baselines per car.
    rows = []
    for fid, pairs in scenes:
        labels = read_label(root / "training" / "label_2" / f"{fid}.txt")
        for k, ci in pairs:
            rec, mesh = cars[ci]
            dims = np.array([labels.dims_hwl[k, 2], labels.dims_hwl[k, 0], labels.dims_hwl[k, 1]])
            true_dims = np.asarray(rec.dims_lhw)
            r = {
                "car": rec.name,
                "frame": fid,
                "k": k,
                "ci": ci,
                "dims": dims,
                "dist": float(np.linalg.norm(labels.location[k])),
            }
            r["median_all"] = shape_scores(space, space.medians["all"], mesh, true_tsdf[ci], true_dims)
            per = {n: shape_scores(space, z, mesh, true_tsdf[ci], true_dims) for n, z in space.medians.items()}
            r["best_median"] = min(per.values(), key=lambda v: v[0])
            r["box"] = (
                chamfer_distance(box_mesh(true_dims), mesh, CHAMFER_POINTS),
                tsdf_iou(box_tsdf(space.grid), true_tsdf[ci]),
            )
            r["encoder"] = shape_scores(space, space.encode(true_tsdf[ci])[0], mesh, true_tsdf[ci], true_dims)
            r["ceiling"] = (
                chamfer_distance(tsdf_to_mesh(true_tsdf[ci], space.grid, true_dims), mesh, CHAMFER_POINTS),
                1.0,
            )
            rows.append(r)

    base = AnnotateConfig()
    variants = {"fit (LIDAR + mask)": base}
    if not args.quick:
        variants["LIDAR only"] = with_weights(base, use_mask=False)
        variants["mask only"] = with_weights(base, use_lidar=False)
        variants["plain greedy"] = with_weights(base, search="plain")
        variants["fit + --refine"] = AnnotateConfig(refine=True)
    if args.sweep:
        for wp in (0.0, 0.25, 1.0, 2.0):
            variants[f"w_prior={wp}"] = with_weights(base, w_prior=wp)
        for wf in (0.0, 1.0, 4.0):
            variants[f"w_free={wf}"] = with_weights(base, w_free=wf)
        for wm in (0.0, 0.3, 1.5):
            variants[f"w_mirror={wm}"] = with_weights(base, w_mirror=wm)
        for wk in (0.3, 3.0):
            variants[f"w_mask={wk}"] = with_weights(base, w_mask=wk)
    for t in args.tries:
        kv = {}
        for part in t.split(","):
            k, v = part.split("=")
            kv[k] = type(getattr(base.fit, k))(
                float(v)
                if isinstance(getattr(base.fit, k), (int, float)) and not isinstance(getattr(base.fit, k), bool)
                else v
            )
        variants[t] = with_weights(base, **kv)
    secs = {}
    for name, cfg in variants.items():
        out = CACHE / "runs" / (hashlib.sha1((args.which + name).encode()).hexdigest()[:8] + ".jsonl")
        for p in (out, out.with_name(out.name + ".partial")):
            p.unlink(missing_ok=True)
        t = time.perf_counter()
        recs = annotate_frames(
            root,
            [s[0] for s in scenes],
            out,
            space_path=space_path,
            cfg=cfg,
            seed=0,
            workers=args.workers,
            masks_dir=root / "training" / "mask_2",
            progress=False,
        )
        wall = time.perf_counter() - t
        by = {(r["frame"], r["label_index"]): r for r in recs}
        for row in rows:
            rr = by[(row["frame"], row["k"])]
            row[name] = shape_scores(
                space,
                np.array(rr["latent"]),
                cars[row["ci"]][1],
                true_tsdf[row["ci"]],
                np.asarray(cars[row["ci"]][0].dims_lhw),
            )
            row[name + "/rec"] = rr
        secs[name] = (
            wall / len(recs),
            float(np.median([r["seconds"] for r in recs])),
            float(np.median([r["decodes"] for r in recs])),
        )
        print(f"  ran {name}: {wall:.1f} s for {len(recs)} instances", flush=True)

    cols = ["median_all", "best_median", "box", "encoder", "ceiling"] + list(variants)
    short = {
        "median_all": "overall median",
        "best_median": "best median*",
        "box": "label box",
        "encoder": "encoder oracle",
        "ceiling": "resolution ceiling",
    }
    print("\nPer car: chamfer-L1 cm / volumetric IoU (* = oracle pick per car)")
    head = f"{'car':<34} {'dist':>5} {'pts':>5} " + " ".join(f"{short.get(c, c)[:18]:>18}" for c in cols)
    print(head)
    for r in rows:
        rec0 = r[list(variants)[0] + "/rec"]
        cells = " ".join(f"{100 * r[c][0]:>9.2f} / {r[c][1]:.3f}" for c in cols)
        print(f"{r['car']:<34} {r['dist']:>5.1f} {rec0['n_points']:>5d} {cells}")
    print("\nMean over the cars (chamfer-L1 cm, volumetric IoU), and per fit: cars where it beats the overall median")
    for c in cols:
        ch = np.array([r[c][0] for r in rows])
        io = np.array([r[c][1] for r in rows])
        extra = ""
        if c in variants:
            med = np.array([r["median_all"][0] for r in rows])
            worse = (ch - med).max()
            extra = (
                f"  beats median on {int((ch < med).sum())}/{len(rows)} cars; worst loss {100 * worse:+.2f} cm; "
                f"{secs[c][0]:.2f} s/instance wall (median {secs[c][1]:.2f} s, {secs[c][2]:.0f} decodes)"
            )
        print(f"  {short.get(c, c):<22} {100 * ch.mean():6.2f} cm  IoU {io.mean():.3f}{extra}")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s; torch threads 2 (workers {args.workers})")
    summary = {
        c: {"chamfer_cm": float(100 * np.mean([r[c][0] for r in rows])), "iou": float(np.mean([r[c][1] for r in rows]))}
        for c in cols
    }
    (CACHE / f"summary_{args.which}.json").write_text(json.dumps(summary, indent=1))
    if args.which == "bundled":
        print(
            "\n(the `apollo` columns: python bench/bench_annotate.py --set apollo; needs the ApolloScape CAD "
            "cars in ../shared, research use only)"
        )
        # The README's real-frame tables are cheap (the bundled space, ~1 min): `make bench` prints them too.
        print("\n== real frames (the bundled 10 cars; also `--real`, which writes the docs/ previews)")
        real_frames(None, args.workers, write_docs=False)
        real_frames_held_out(None, args.workers)


def real_frames(space_path, workers: int, write_docs: bool = True) -> None:
    """Annotate the bundled KITTI frames; print the per-car table of fit vs mean shape; write docs/ previews."""
    import cv2

    from augkit.annotate import annotate_frames
    from augkit.kitti import list_frames
    from augkit.resources import bundled_kitti_root

    root = bundled_kitti_root()
    ids = list_frames(root)
    out = CACHE / "real" / "SHAPES.jsonl"
    prev = CACHE / "real" / "preview"
    for p in (out, out.with_name(out.name + ".partial")):
        p.unlink(missing_ok=True)
    t = time.perf_counter()
    recs = annotate_frames(root, ids, out, space_path=space_path, workers=workers, preview_dir=prev, progress=False)
    wall = time.perf_counter() - t
    print(
        f"{len(recs)} cars of {len(ids)} bundled frames in {wall:.1f} s ({wall / len(recs):.2f} s/car incl. previews; "
        f"median fit {np.median([r['seconds'] for r in recs]):.2f} s, {np.median([r['decodes'] for r in recs]):.0f} "
        "decodes)"
    )
    print(
        "\n| frame | line | points | mask | points-to-surface fit / mean (cm) | mask IoU fit / mean | start | quality |"
    )
    print("|---|---|---|---|---|---|---|---|")

    def cm(x):
        return "-" if x is None else f"{100 * x:.1f}"

    def iou(x):
        return "-" if x is None else f"{x:.3f}"

    for r in recs:
        m = r["mean_shape"]
        q = "ok" if r["quality"]["ok"] else r["quality"]["reason"]
        print(
            f"| {r['frame']} | {r['label_index']} | {r['n_points']} | {r['mask_source']} | "
            f"{cm(r['points_to_surface_m'])} / {cm(m['points_to_surface_m'])} | {iou(r['mask_iou'])} / "
            f"{iou(m['mask_iou'])} | "
            f"{r['start_median']} | {q} |"
        )
    both = [
        r for r in recs if r["points_to_surface_m"] is not None and r["mean_shape"]["points_to_surface_m"] is not None
    ]
    if both:
        better = sum(r["points_to_surface_m"] < r["mean_shape"]["points_to_surface_m"] for r in both)
        print(
            f"\nfit closer to the points than the mean shape on {better}/{len(both)} cars; median "
            f"{100 * np.median([r['points_to_surface_m'] for r in both]):.1f} cm vs "
            f"{100 * np.median([r['mean_shape']['points_to_surface_m'] for r in both]):.1f} cm"
        )
    ious = [r for r in recs if r["mask_iou"] is not None and r["mean_shape"]["mask_iou"] is not None]
    if ious:
        print(
            f"mask IoU: fit {np.mean([r['mask_iou'] for r in ious]):.3f} vs mean shape "
            f"{np.mean([r['mean_shape']['mask_iou'] for r in ious]):.3f} (average over {len(ious)} cars)"
        )
    if not write_docs:
        return
    docs = REPO / "docs"
    for fid in ("000008", "000004"):
        img = cv2.imread(str(prev / f"{fid}.png"))
        if img is None:
            continue
        small = cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(docs / f"annotate_{fid}.png"), small, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        print(f"wrote docs/annotate_{fid}.png ({(docs / f'annotate_{fid}.png').stat().st_size // 1024} kB)")


def real_frames_held_out(space_path, workers: int, held_share: float = 0.2) -> None:
    """The fit-vs-mean-shape comparison on points the fit did not see: 20 % of each car's
    points (inside its label box, above the 12 cm ground clearance; a fixed draw per car) are
    taken out of a copy of the bundled frames' scans, the copy is annotated, and the median
    distance of the held-out points to the fitted mesh and to the mean shape is printed."""
    import shutil

    from augkit.annotate import annotate_frames
    from augkit.geometry import points_in_boxes, yaw_to_matrix
    from augkit.kitti import list_frames, load_frame, read_velodyne, write_velodyne
    from augkit.resources import bundled_kitti_root, bundled_space_path
    from augkit.shape.mesh import point_to_mesh_distance
    from augkit.shape.space import ShapeSpace

    src = bundled_kitti_root()
    root = CACHE / "real_held_out" / "kitti"
    shutil.rmtree(root.parent, ignore_errors=True)
    shutil.copytree(src / "training", root / "training", ignore=shutil.ignore_patterns("partial"))
    held: dict[tuple[str, int], np.ndarray] = {}
    for fid in list_frames(root):
        f = load_frame(root, fid)
        velo = read_velodyne(root / "training" / "velodyne" / f"{fid}.bin")
        pts = f.calib.velo_to_rect(velo[:, :3])
        drop = np.zeros(len(pts), bool)
        for k in np.flatnonzero(f.labels.type == "Car"):
            b = f.labels.boxes[k]
            idx = np.flatnonzero(points_in_boxes(pts, b, margin=0.1))
            obj = (pts[idx] - b[:3]) @ yaw_to_matrix(b[6])
            idx, obj = idx[obj[:, 1] < -0.12], obj[obj[:, 1] < -0.12]
            pick = np.random.default_rng([int(fid), int(k)]).random(len(idx)) < held_share
            held[(fid, int(k))] = obj[pick]
            drop[idx[pick]] = True
        write_velodyne(root / "training" / "velodyne" / f"{fid}.bin", velo[~drop])
    out = root.parent / "SHAPES.jsonl"
    recs = annotate_frames(root, list_frames(root), out, space_path=space_path, workers=workers, progress=False)
    space = ShapeSpace.load(space_path or bundled_space_path())
    mean = space.medians["all"]
    print(f"\nHeld-out points ({held_share:.0%} of each car's points left out of the scan the fit sees):")
    print(
        "| frame | line | fit points | held-out points | held-out points-to-surface fit / mean shape (cm) | "
        "fit points: fit / mean shape (cm) |"
    )
    print("|---|---|---|---|---|---|")
    rows = []
    for r in recs:
        h = held[(r["frame"], r["label_index"])]
        if len(h) < 3 or r["points_to_surface_m"] is None:
            print(f"| {r['frame']} | {r['label_index']} | {r['n_points']} | {len(h)} | - | - |")
            continue
        dims = r["dims_lhw"]
        fit = float(np.median(point_to_mesh_distance(h, space.decode_mesh(np.array(r["latent"]), dims))))
        mn = float(np.median(point_to_mesh_distance(h, space.decode_mesh(mean, dims))))
        rows.append((fit, mn))
        print(
            f"| {r['frame']} | {r['label_index']} | {r['n_points']} | {len(h)} | {100 * fit:.1f} / {100 * mn:.1f} | "
            f"{100 * r['points_to_surface_m']:.1f} / {100 * r['mean_shape']['points_to_surface_m']:.1f} |"
        )
    if rows:
        a = np.array(rows)
        print(
            f"\nheld out: fit closer than the mean shape on {int((a[:, 0] < a[:, 1]).sum())}/{len(a)} cars; median "
            f"{100 * np.median(a[:, 0]):.1f} cm vs {100 * np.median(a[:, 1]):.1f} cm"
        )


if __name__ == "__main__":
    main()
