"""Shape-space benchmark: ground contact, held-out real cars, class medians, AE vs PCA, smoothness, timings.

Prints every "Must show" figure of the shape-space issues:

1. Reconstruction of the bundled space's training assets — volumetric IoU of decoded vs input
   TSDF and symmetric surface chamfer distance (cm, meshes at the asset's metric size) —
   autoencoder vs PCA at the same latent size.
2. Ground contact: lowest decoded point above the box bottom, wheels touching the ground in
   the four quadrants, clearance under the body between the axles — for every median and every
   training latent, beside the input TSDFs.
3. The 67 ApolloScape cars (``../shared``; skipped when absent, saying so): none of their meshes
   is in the bundled space's training set, but the parametric family's proportions were measured
   on them, so they are not unseen (in-sample for proportions):
   bundled AE (encoder, and encoder + latent fit), the best class median per car, PCA-6 and its
   best class median, against the ApolloScape mean TSDF (leave-one-out: the mean of the other
   66). Which median each real car is nearest to, per class.
4. (``--apollo-space``) a space built from ApolloScape itself: train on 55, test on 12.
5. Smoothness: share of decoded shapes that are non-empty with the largest connected piece
   carrying >= 95 % of the surface — slerps between every pair of medians (20 steps), 200
   latents from the cap the training latents occupy, PCA at +-2 sigma, and (for information)
   200 uniform points on the whole sphere.
6. Timings: TSDF per asset, decode + marching cubes per shape.

Pictures (``--pictures DIR``, default ``docs/``): ``shape_medians_side.png`` (the medians from
the side with the ground line) and ``shape_reconstructions.png`` (raw CAD, its TSDF mesh and its
decode for CC0 cars the space never saw); the same for a few ApolloScape cars goes to
``out/bench_shape/`` only (their meshes may not be redistributed).

TSDFs are cached under ``out/bench_cache/`` (keyed by asset, grid and the TSDF / asset /
generator code), so a second run skips that step; nothing derived from ApolloScape is written
anywhere else.

Usage: ``python bench/bench_shape_space.py [--space SPACE] [--apollo-space] [--no-cache] [--pictures DIR]``
"""

from __future__ import annotations

import argparse
import hashlib
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

from augkit.errors import EmptyIsosurfaceError  # noqa: E402
from augkit.lab.pca_space import fit_pca  # noqa: E402
from augkit.shape import assets  # noqa: E402
from augkit.shape.grid import GridSpec  # noqa: E402
from augkit.shape.mesh import (  # noqa: E402
    chamfer_distance,
    ground_contact,
    largest_component_fraction,
    tsdf_iou,
    tsdf_to_mesh,
)
from augkit.shape.space import ShapeSpace, build_space, sample_cap, sample_sphere, slerp  # noqa: E402

CACHE = REPO / "out" / "bench_cache"
N_HELD_OUT = 12
CHAMFER_POINTS = 2000


def _cache_key(rec, grid: GridSpec) -> str:
    code = (REPO / "augkit" / "shape" / "tsdf.py").read_bytes() + (REPO / "augkit" / "shape" / "assets.py").read_bytes()
    if rec.path.startswith("parametric:"):  # generated: the generator and its ranges are the input
        code += (REPO / "augkit" / "shape" / "parametric.py").read_bytes()
        code += (REPO / "assets_spec" / "parametric_cars.json").read_bytes()
    src = f"{rec}|{grid}|".encode() + code
    return f"{rec.name}_{hashlib.sha1(src).hexdigest()[:12]}.npy"


def _tsdf_job(args):
    rec, grid = args
    from augkit.shape.tsdf import mesh_to_tsdf

    t = time.perf_counter()
    tsdf = mesh_to_tsdf(assets.load_asset(rec), grid, np.asarray(rec.dims_lhw, dtype=np.float64))
    return tsdf, time.perf_counter() - t


def compute_tsdfs(records, grid: GridSpec, use_cache: bool, workers: int = 2):
    """(N, X, Y, Z) TSDFs of the records, and the seconds each freshly computed one took."""
    out = [None] * len(records)
    todo = []
    for i, r in enumerate(records):
        p = CACHE / _cache_key(r, grid)
        if use_cache and p.is_file():
            out[i] = np.load(p)
        else:
            todo.append(i)
    times = []
    if todo:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            for i, (tsdf, dt) in zip(todo, ex.map(_tsdf_job, [(records[i], grid) for i in todo])):
                out[i] = tsdf
                times.append(dt)
                if use_cache:
                    CACHE.mkdir(parents=True, exist_ok=True)
                    np.save(CACHE / _cache_key(records[i], grid), tsdf)
    return np.stack(out), times


def reconstruction(name, truth, decoded, dims, grid):
    """Per-asset IoU and chamfer (cm) of decoded vs input TSDFs; (K,) arrays, NaN chamfer when empty."""
    iou = np.array([tsdf_iou(a, b) for a, b in zip(truth, decoded)])
    cham = np.full(len(truth), np.nan)
    for i, (a, b, d) in enumerate(zip(truth, decoded, dims)):
        try:
            cham[i] = 100 * chamfer_distance(tsdf_to_mesh(a, grid, d), tsdf_to_mesh(b, grid, d), CHAMFER_POINTS, seed=i)
        except EmptyIsosurfaceError:
            pass
    return iou, cham


def summary(label, iou, cham):
    c = cham[np.isfinite(cham)]
    empty = int(np.isnan(cham).sum())
    return (
        f"  {label:<34s} IoU mean {iou.mean():.3f}  median {np.median(iou):.3f}  min {iou.min():.3f}   "
        f"chamfer cm mean {c.mean() if len(c) else np.nan:5.2f}  median {np.median(c) if len(c) else np.nan:5.2f}"
        + (f"  ({empty} empty decodes)" if empty else "")
    )


def per_asset_table(names, classes, cols):
    heads = " ".join(f"{h:>12s}" for h in cols)
    print(f"  {'asset':<34s} {'class':<10s} {heads}")
    for i, (n, c) in enumerate(zip(names, classes)):
        print(f"  {n:<34s} {c:<10s} " + " ".join(f"{v[i]:12.3f}" for v in cols.values()))


def smooth_share(tsdfs, grid, dims):
    """Share of TSDFs whose mesh is non-empty with the largest piece >= 95 % of its area; (share, n_empty)."""
    ok, empty = 0, 0
    for t in tsdfs:
        try:
            frac = largest_component_fraction(tsdf_to_mesh(t, grid, dims))
        except EmptyIsosurfaceError:
            empty += 1
            continue
        ok += frac >= 0.95
    return ok / len(tsdfs), empty


def ground_table(label, meshes_dims):
    """Print ground-contact figures of (mesh, dims) pairs; returns the list of ground_contact dicts."""
    gcs = [ground_contact(m, d) for m, d in meshes_dims]
    gap = np.array([g["gap_m"] for g in gcs]) * 100
    clr = np.array([g["clearance_m"] for g in gcs]) * 100
    four = sum(g["wheels"] == 4 for g in gcs)
    print(
        f"  {label:<40s} n {len(gcs):3d}  lowest point above box bottom cm: max {gap.max():5.1f} mean "
        f"{gap.mean():5.1f}  "
        f"within 2 cm {int((gap <= 2.0).sum()):3d}/{len(gcs)}  4 wheels (quadrant low <= 5 cm) {four:3d}/{len(gcs)}  "
        f"clearance between axles cm median {np.median(clr):4.1f} (> 10 cm: {int((clr > 10.0).sum())}/{len(gcs)})  "
        f"standing {sum(g['standing'] for g in gcs)}/{len(gcs)}"
    )
    return gcs


def decode_meshes(tsdfs, grid, dims):
    out = []
    for t, d in zip(tsdfs, dims):
        try:
            out.append((tsdf_to_mesh(t, grid, d), d))
        except EmptyIsosurfaceError:
            pass
    return out


def iou_matrix(a, b):
    """(len(a), len(b)) volumetric IoU of the inside voxels of two TSDF stacks."""
    oa = (a < 0).reshape(len(a), -1).astype(np.float32)
    ob = (b < 0).reshape(len(b), -1).astype(np.float32)
    inter = oa @ ob.T
    return inter / (oa.sum(1)[:, None] + ob.sum(1)[None] - inter)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--space", default=None, help="shape space .npz (default: the bundled one)")
    ap.add_argument("--apollo-space", action="store_true", help="also train a space on 55 ApolloScape cars (slow)")
    ap.add_argument("--ae-steps", type=int, default=600, help="training steps of the ApolloScape space")
    ap.add_argument("--fit-steps", type=int, default=100, help="latent refinement steps for held-out cars")
    ap.add_argument("--time-tsdf", type=int, default=4, help="TSDFs always computed afresh, for the timing")
    ap.add_argument("--no-cache", action="store_true", help="recompute every TSDF")
    ap.add_argument("--pictures", default=str(REPO / "docs"), help="folder for the README pictures ('' = none)")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    rng = np.random.default_rng(0)
    space = ShapeSpace.load(args.space)
    grid = space.grid
    d = space.latent_dim
    print(
        f"== shape space: {args.space or 'bundled'}  ({len(space.names)} training assets, {d}-D, grid {grid.shape}, "
        f"decoder {space.config.decoder}, CPU threads {space.config.threads}, {os.cpu_count()} cores)"
    )

    # ---------------------------------------------------------------- training assets
    by_name = {r.name: r for r in assets.bundled_manifest()}
    missing = [n for n in space.names if n not in by_name]
    if missing:
        print(f"  note: {len(missing)} training assets are not in the bundled manifest, skipped: {missing[:3]}")
    train_recs = [by_name[n] for n in space.names if n in by_name]
    train, t_train_tsdf = compute_tsdfs(train_recs, grid, not args.no_cache)
    train_dims = np.array([r.dims_lhw for r in train_recs])
    pca = fit_pca(train, d)
    ae_dec = space.decode_tsdf(space.encode(train))
    pca_dec = pca.decode(pca.encode(train))
    ae_iou, ae_ch = reconstruction("ae", train, ae_dec, train_dims, grid)
    pca_iou, pca_ch = reconstruction("pca", train, pca_dec, train_dims, grid)
    print(f"\n== 1. reconstruction on the {len(train)} training assets (latent size {d})")
    real = [i for i, r in enumerate(train_recs) if not r.path.startswith("parametric:")]
    per_asset_table(
        [train_recs[i].name for i in real],
        [train_recs[i].car_class for i in real],
        {"AE IoU": ae_iou[real], "PCA IoU": pca_iou[real], "AE cm": ae_ch[real], "PCA cm": pca_ch[real]},
    )
    print(summary("autoencoder, all", ae_iou, ae_ch))
    print(summary(f"PCA-{d}, all", pca_iou, pca_ch))
    if real:
        print(summary("autoencoder, CC0 CAD cars", ae_iou[real], ae_ch[real]))
        print(summary(f"PCA-{d}, CC0 CAD cars", pca_iou[real], pca_ch[real]))

    # ---------------------------------------------------------------- ground contact
    print("\n== 2. ground contact (lowest point, four wheels, gap under the body), meshes at their box size")
    med_names = list(space.medians)
    med_tsdf = space.decode_tsdf(np.stack([space.medians[n] for n in med_names]))
    med_dims = [space.class_dims(n) for n in med_names]
    ground_table("input TSDFs of the training assets", decode_meshes(train, grid, train_dims))
    gc_med = ground_table("the medians (at their class's median size)", decode_meshes(med_tsdf, grid, med_dims))
    for n, g in zip(med_names, gc_med):
        print(
            f"    median {n:<10s} gap {100 * g['gap_m']:5.1f} cm  wheels {g['wheels']}  clearance "
            f"{100 * g['clearance_m']:5.1f} cm"
            f"  standing {g['standing']}"
        )
    ground_table("every training latent", decode_meshes(space.decode_tsdf(space.latents), grid, space.dims_lhw))
    centre, radius = space.cap()
    cap = sample_cap(centre, radius, 200, rng)
    ground_table(
        "200 latents from the training cap",
        decode_meshes(space.decode_tsdf(cap), grid, [space.class_dims("all")] * len(cap)),
    )

    # ---------------------------------------------------------------- held-out ApolloScape
    apollo_recs = assets.apolloscape_manifest()
    t_apollo_tsdf: list[float] = []
    train_s_apollo = None
    pic_dir = Path(args.pictures) if args.pictures else None
    if not apollo_recs:
        print(
            f"\n== 3./4. ApolloScape models not found at {assets.APOLLOSCAPE_DIR}: the README's ApolloScape "
            "tables (held-out real cars, per class, nearest medians, ground contact row) are not reproduced here; "
            "they need the 67 ApolloScape CAD cars in ../shared/data/car_models/apolloscape_license_unclear "
            "(research use only, not redistributed)"
        )
    else:
        apollo, t_apollo_tsdf = compute_tsdfs(apollo_recs, grid, not args.no_cache)
        a_dims = np.array([r.dims_lhw for r in apollo_recs])
        a_names, a_cls = [r.name for r in apollo_recs], np.array([r.car_class for r in apollo_recs])
        n_a = len(apollo)
        loo_mean = (apollo.sum(axis=0, keepdims=True) - apollo) / (n_a - 1)
        enc_z = space.encode(apollo)
        ae_iou2, ae_ch2 = reconstruction("ae", apollo, space.decode_tsdf(enc_z), a_dims, grid)
        t0 = time.perf_counter()
        fit_z = space.fit(apollo, steps=args.fit_steps)
        fit_s = (time.perf_counter() - t0) / n_a
        fit_dec = space.decode_tsdf(fit_z)
        fit_iou2, fit_ch2 = reconstruction("fit", apollo, fit_dec, a_dims, grid)
        pca_iou2, pca_ch2 = reconstruction("pca", apollo, pca.decode(pca.encode(apollo)), a_dims, grid)
        mean_iou2, mean_ch2 = reconstruction("mean", apollo, loo_mean, a_dims, grid)
        # Best class median per car (AE medians; PCA: the coordinate-wise median code of each class).
        cls_names = [n for n in med_names if n != "all"]
        m_iou = iou_matrix(apollo, med_tsdf)  # (67, M)
        best_m = m_iou.argmax(axis=1)
        med_best_tsdf = med_tsdf[best_m]
        med_iou2, med_ch2 = reconstruction("median", apollo, med_best_tsdf, a_dims, grid)
        codes = pca.encode(train)
        train_cls = np.array([r.car_class for r in train_recs])
        pca_meds = np.stack([np.median(codes[train_cls == c], axis=0) for c in cls_names] + [np.median(codes, axis=0)])
        pca_med_tsdf = pca.decode(pca_meds)
        pbest = iou_matrix(apollo, pca_med_tsdf).argmax(axis=1)
        pmed_iou2, pmed_ch2 = reconstruction("pca median", apollo, pca_med_tsdf[pbest], a_dims, grid)
        print(
            f"\n== 3. the {n_a} ApolloScape models: no mesh of them in the bundled space's training set, but NOT "
            "unseen: the parametric family's proportions (assets_spec/parametric_cars.json) were measured on them"
        )
        print(summary("bundled AE, encoder", ae_iou2, ae_ch2))
        print(summary(f"bundled AE, encoder + {args.fit_steps}-step fit", fit_iou2, fit_ch2) + f"  [{fit_s:.2f} s/car]")
        print(summary("bundled AE, best class median per car", med_iou2, med_ch2))
        print(summary(f"bundled PCA-{d}", pca_iou2, pca_ch2))
        print(summary(f"bundled PCA-{d}, best class median per car", pmed_iou2, pmed_ch2))
        print(summary("ApolloScape mean TSDF (mean of the other 66)", mean_iou2, mean_ch2))
        for c in CLASS_ORDER:
            sel = a_cls == c
            if sel.any():
                print(
                    f"    {c:<10s} n {int(sel.sum()):2d}  AE fit IoU {fit_iou2[sel].mean():.3f}  encoder "
                    f"{ae_iou2[sel].mean():.3f}"
                    f"  best median {med_iou2[sel].mean():.3f}  PCA {pca_iou2[sel].mean():.3f}  mean TSDF "
                    f"{mean_iou2[sel].mean():.3f}"
                )
        # Which median is each real car nearest to (IoU of the median's decode)?
        print("  nearest class median (rows: the real car's class; columns: the median it is nearest to, IoU):")
        print("    " + " " * 11 + "".join(f"{n:>11s}" for n in cls_names))
        m_cls = m_iou[:, [med_names.index(n) for n in cls_names]]
        near = m_cls.argmax(axis=1)
        for c in CLASS_ORDER:
            sel = a_cls == c
            if sel.any():
                print(f"    {c:<11s}" + "".join(f"{int((near[sel] == j).sum()):11d}" for j in range(len(cls_names))))
        if "suv" in cls_names:
            suv = a_cls == "suv"
            print(
                f"  SUVs nearest the SUV median: {int((near[suv] == cls_names.index('suv')).sum())}/{int(suv.sum())};"
                " non-SUVs nearest a non-SUV median: "
                f"{int((near[~suv] != cls_names.index('suv')).sum())}/{int((~suv).sum())}"
            )
        mm = iou_matrix(med_tsdf, med_tsdf)
        print(
            "  IoU between the medians' decodes: "
            + ", ".join(
                f"{a}/{b} {mm[i, j]:.3f}"
                for i, a in enumerate(med_names)
                for j, b in enumerate(med_names)
                if j > i and "all" not in (a, b)
            )
        )
        # Nearest training latent of each real car: CC0 or parametric?
        nn = np.argmax(fit_z @ space.latents.T, axis=1)
        from_real = sum(
            not by_name[space.names[i]].path.startswith("parametric:") for i in nn if space.names[i] in by_name
        )
        print(
            f"  nearest training latent of each real car (after the fit): {from_real} CC0 CAD, {n_a - from_real} "
            "parametric"
        )
        ground_table("decodes of the 67 (encoder + fit)", decode_meshes(fit_dec, grid, a_dims))
        # How close the training set itself is to real cars (no autoencoder involved).
        par = np.array([r.path.startswith("parametric:") for r in train_recs])
        nn_par = iou_matrix(apollo, train[par]).max(axis=1)
        nn_cc0 = iou_matrix(apollo, train[~par]).max(axis=1) if (~par).any() else np.zeros(n_a)
        fam_mean = np.mean([tsdf_iou(train[par].mean(axis=0), a) for a in apollo])
        print(
            f"  training set vs the real cars: nearest parametric car IoU mean {nn_par.mean():.3f}, nearest CC0 car "
            f"{nn_cc0.mean():.3f}; mean TSDF of the parametric family {fam_mean:.3f}"
        )
        if pic_dir is not None:
            _apollo_picture(apollo_recs, apollo, fit_dec, fit_iou2, grid)

        if args.apollo_space:
            # A space built from ApolloScape: a fixed split 55 / 12.
            order = np.random.default_rng(1234).permutation(n_a)
            test_idx, train_idx = np.sort(order[:N_HELD_OUT]), np.sort(order[N_HELD_OUT:])
            t0 = time.perf_counter()
            from augkit.shape.autoencoder import AutoencoderConfig

            a_space = build_space(
                apollo[train_idx],
                [a_names[i] for i in train_idx],
                list(a_cls[train_idx]),
                a_dims[train_idx],
                grid,
                AutoencoderConfig(steps=args.ae_steps),
                seed=0,
                progress=False,
            )
            train_s_apollo = time.perf_counter() - t0
            a_pca = fit_pca(apollo[train_idx], d)
            te, te_dims = apollo[test_idx], a_dims[test_idx]
            r_ae = reconstruction("ae", te, a_space.decode_tsdf(a_space.encode(te)), te_dims, grid)
            r_fit = reconstruction("fit", te, a_space.decode_tsdf(a_space.fit(te, steps=args.fit_steps)), te_dims, grid)
            r_pca = reconstruction("pca", te, a_pca.decode(a_pca.encode(te)), te_dims, grid)
            r_mean = reconstruction(
                "mean", te, np.repeat(apollo[train_idx].mean(0, keepdims=True), len(te), 0), te_dims, grid
            )
            print(
                f"\n== 4. space built from ApolloScape: trained on {len(train_idx)} ({args.ae_steps} steps, "
                f"{train_s_apollo:.0f} s), tested on {len(test_idx)} held out"
            )
            print(summary("Apollo autoencoder, held out", *r_ae))
            print(summary(f"Apollo AE + {args.fit_steps}-step fit, held out", *r_fit))
            print(summary(f"Apollo PCA-{d}, held out", *r_pca))
            print(summary("mean TSDF of the 55, held out", *r_mean))
            print(summary("bundled AE + fit, same 12", fit_iou2[test_idx], fit_ch2[test_idx]))

    # ---------------------------------------------------------------- pictures
    if pic_dir is not None:
        from augkit.viz.shape_space import render_medians_side

        render_medians_side(space, pic_dir / "shape_medians_side.png")
        _cc0_picture(space, grid, pic_dir / "shape_reconstructions.png", args.fit_steps)
        print(f"\n  pictures: {pic_dir / 'shape_medians_side.png'}, {pic_dir / 'shape_reconstructions.png'}")

    # ---------------------------------------------------------------- smoothness
    print("\n== 5. smoothness of the bundled space (non-empty and largest piece >= 95 % of the surface)")
    dims_all = space.class_dims("all")
    paths = np.concatenate(
        [
            slerp(space.medians[a], space.medians[b], np.linspace(0, 1, 20))
            for i, a in enumerate(med_names)
            for b in med_names[i + 1 :]
        ]
    )
    sphere = sample_sphere(d, 200, rng)
    t0 = time.perf_counter()
    n_timed = 20
    for z in cap[:n_timed]:
        try:
            space.decode_mesh(z, dims_all)
        except EmptyIsosurfaceError:
            pass
    decode_mc_ms = 1000 * (time.perf_counter() - t0) / n_timed
    axis = np.concatenate([np.eye(d) * 2, -np.eye(d) * 2])
    corners = rng.choice([-2.0, 2.0], size=(200, d))
    gauss = rng.standard_normal((200, d))
    rows = [
        (f"AE slerps, {len(med_names) * (len(med_names) - 1) // 2} median pairs x 20", space.decode_tsdf(paths)),
        (f"AE cap (radius {np.degrees(radius):.0f} deg), 200", space.decode_tsdf(cap)),
        (f"PCA-{d} one coefficient at +-2 sigma, {len(axis)}", pca.decode(axis)),
        (f"PCA-{d} all coefficients +-2 sigma, 200", pca.decode(corners)),
        (f"PCA-{d} Gaussian N(0, sigma^2), 200", pca.decode(gauss)),
        ("AE whole sphere, uniform, 200 (info)", space.decode_tsdf(sphere)),
    ]
    for label, tsdfs in rows:
        share, empty = smooth_share(tsdfs, grid, dims_all)
        print(f"  {label:<46s} {100 * share:6.1f} % good" + (f"   ({empty} empty)" if empty else ""))

    # ---------------------------------------------------------------- timings
    print("\n== 6. timings (this machine; wall clock, shared CPU)")
    tt = t_train_tsdf + t_apollo_tsdf
    if not tt and args.time_tsdf:
        sample = (train_recs[:: max(1, len(train_recs) // args.time_tsdf)] + apollo_recs[:1])[: args.time_tsdf]
        tt = compute_tsdfs(sample, grid, use_cache=False)[1]
    if tt:
        print(
            f"  TSDF per asset (2 worker processes): mean {np.mean(tt):.2f} s, median {np.median(tt):.2f} s, "
            f"over {len(tt)} computed now"
        )
    print(
        f"  autoencoder training, bundled space: see `make shape-space` (its summary line prints the time; "
        f"{space.config.steps} steps of {space.config.batch_size} on {space.meta.get('n_assets')} assets)"
    )
    if train_s_apollo is not None:
        print(
            f"  autoencoder training, ApolloScape space: {train_s_apollo:.0f} s for {args.ae_steps} steps on 55 assets"
        )
    print(f"  decode + marching cubes per shape: {decode_mc_ms:.0f} ms (mean of {n_timed})")
    print(f"  total bench time: {time.perf_counter() - t_start:.0f} s")
    return 0


CLASS_ORDER = ("small_car", "car", "large_car", "suv")

#: CC0 Quaternius cars the bundled space never saw (left out as too toy-like, see assets_spec/README.md):
#: the README picture shows how the space projects them onto its real-car shapes.
UNSEEN_CC0 = (
    ("quaternius_basic_BasicCar.obj", "cm", "+y", "z", 1, "car"),
    ("quaternius_public_Taxi.obj", "cm", "+y", "z", 1, "car"),
    ("quaternius_car_SimpleCar.obj", "m", "+z", "x", 1, "small_car"),
)


def _cc0_picture(space, grid, out_png, fit_steps):
    from augkit.shape.tsdf import mesh_to_tsdf
    from augkit.viz.shape_space import render_reconstructions

    folder = REPO.parent / "shared" / "data" / "car_models" / "quaternius_cc0"
    rows = []
    for f, units, up, length, sign, _ in UNSEEN_CC0:
        if not (folder / f).is_file():
            continue
        raw, dims, _ = assets.body_box(
            assets.load_mesh(folder / f, units=units, up_axis=up, length_axis=length, forward_sign=sign)
        )
        tsdf = mesh_to_tsdf(raw, grid, np.array(dims))
        z = space.fit(tsdf[None], steps=fit_steps)
        dec = space.decode_tsdf(z)[0]
        rows.append(
            (
                f[:-4].replace("quaternius_", ""),
                raw,
                tsdf_to_mesh(tsdf, grid, dims),
                tsdf_to_mesh(dec, grid, dims),
                f"IoU {tsdf_iou(tsdf, dec):.3f}",
            )
        )
    # One of the bundled CC0 cars beside them, for comparison (a training car: its latent is fitted the same way).
    rec = next(r for r in assets.bundled_manifest() if r.name == "quaternius_SUV")
    raw = assets.load_asset(rec)
    tsdf = mesh_to_tsdf(raw, grid, np.array(rec.dims_lhw))
    dec = space.decode_tsdf(space.fit(tsdf[None], steps=fit_steps))[0]
    rows.append(
        (
            "realistic_SUV (training car)",
            raw,
            tsdf_to_mesh(tsdf, grid, rec.dims_lhw),
            tsdf_to_mesh(dec, grid, rec.dims_lhw),
            f"IoU {tsdf_iou(tsdf, dec):.3f}",
        )
    )
    render_reconstructions(rows, out_png)


def _apollo_picture(recs, tsdfs, decoded, ious, grid):
    """Local-only picture (out/bench_shape/): ApolloScape meshes must not be redistributed."""
    from augkit.viz.shape_space import render_reconstructions

    pick = np.argsort(ious)[[0, len(ious) // 2, -1]]
    rows = [
        (
            recs[i].name,
            assets.load_asset(recs[i]),
            tsdf_to_mesh(tsdfs[i], grid, recs[i].dims_lhw),
            tsdf_to_mesh(decoded[i], grid, recs[i].dims_lhw),
            f"IoU {ious[i]:.3f}",
        )
        for i in pick
    ]
    render_reconstructions(rows, REPO / "out" / "bench_shape" / "apollo_reconstructions.png")


if __name__ == "__main__":
    raise SystemExit(main())
