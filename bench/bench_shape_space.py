"""Shape-space benchmark: reconstruction (AE vs PCA), held-out real cars, smoothness, timings.

Prints every "Must show" figure of the shape-space issue:

1. Reconstruction per asset — volumetric IoU of decoded vs input TSDF and symmetric surface
   chamfer distance (cm, meshes at the asset's metric size) — autoencoder vs PCA at the same
   latent size, on the bundled space's training assets.
2. The same on ApolloScape cars the bundled space never saw (from ``../shared``; skipped when
   absent), with the mean training TSDF as the trivial baseline.
3. A space built from ApolloScape itself: train on 55, test on the 12 held out (fixed split),
   AE vs PCA vs the mean TSDF of the 55.
4. Smoothness: share of decoded shapes that are non-empty with the largest connected piece
   carrying >= 95 % of the surface — slerps between every pair of medians (20 steps), 200
   latents from the cap the training latents occupy, PCA at +-2 sigma, and (for information)
   200 uniform points on the whole sphere.
5. Timings: TSDF per asset, autoencoder training, decode + marching cubes per shape.

TSDFs are cached under ``out/bench_cache/`` (keyed by asset, grid and the TSDF code), so
a second run skips that step; nothing derived from ApolloScape is written anywhere else.

Usage: ``python bench/bench_shape_space.py [--space SPACE] [--ae-steps N] [--no-cache]``
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from augkit.errors import EmptyIsosurfaceError  # noqa: E402
from augkit.shape import assets  # noqa: E402
from augkit.shape.grid import GridSpec  # noqa: E402
from augkit.shape.mesh import chamfer_distance, largest_component_fraction, tsdf_iou, tsdf_to_mesh  # noqa: E402
from augkit.shape.pca import fit_pca  # noqa: E402
from augkit.shape.space import ShapeSpace, build_space, sample_cap, sample_sphere, slerp  # noqa: E402

CACHE = REPO / "out" / "bench_cache"
N_HELD_OUT = 12
CHAMFER_POINTS = 2000


def _cache_key(rec, grid: GridSpec) -> str:
    code = (REPO / "augkit" / "shape" / "tsdf.py").read_bytes()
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
    return (f"  {label:<34s} IoU mean {iou.mean():.3f}  median {np.median(iou):.3f}  min {iou.min():.3f}   "
            f"chamfer cm mean {c.mean() if len(c) else np.nan:5.2f}  median {np.median(c) if len(c) else np.nan:5.2f}"
            + (f"  ({empty} empty decodes)" if empty else ""))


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--space", default=None, help="shape space .npz (default: the bundled one)")
    ap.add_argument("--ae-steps", type=int, default=600, help="training steps of the ApolloScape space")
    ap.add_argument("--fit-steps", type=int, default=100, help="latent refinement steps for held-out cars")
    ap.add_argument("--time-tsdf", type=int, default=4, help="TSDFs always computed afresh, for the timing")
    ap.add_argument("--no-cache", action="store_true", help="recompute every TSDF")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    rng = np.random.default_rng(0)
    space = ShapeSpace.load(args.space)
    grid = space.grid
    d = space.latent_dim
    print(f"== shape space: {args.space or 'bundled'}  ({len(space.names)} training assets, {d}-D, grid {grid.shape}, "
          f"CPU threads {space.config.threads}, {os.cpu_count()} cores)")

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
    per_asset_table([r.name for r in train_recs], [r.car_class for r in train_recs],
                    {"AE IoU": ae_iou, "PCA IoU": pca_iou, "AE cm": ae_ch, "PCA cm": pca_ch})
    print(summary("autoencoder", ae_iou, ae_ch))
    print(summary(f"PCA-{d}", pca_iou, pca_ch))
    real = [i for i, r in enumerate(train_recs) if not r.path.startswith("parametric:")]
    if real:
        print(summary("autoencoder, CC0 realistic only", ae_iou[real], ae_ch[real]))
        print(summary(f"PCA-{d}, CC0 realistic only", pca_iou[real], pca_ch[real]))

    # ---------------------------------------------------------------- held-out ApolloScape
    apollo_recs = assets.apolloscape_manifest()
    t_apollo_tsdf: list[float] = []
    train_s_apollo = None
    if not apollo_recs:
        print(f"\n== 2./3. ApolloScape models not found at {assets.APOLLOSCAPE_DIR}: skipped")
    else:
        apollo, t_apollo_tsdf = compute_tsdfs(apollo_recs, grid, not args.no_cache)
        a_dims = np.array([r.dims_lhw for r in apollo_recs])
        a_names, a_cls = [r.name for r in apollo_recs], [r.car_class for r in apollo_recs]
        mean_tsdf = np.repeat(train.mean(axis=0, keepdims=True), len(apollo), axis=0)
        ae_iou2, ae_ch2 = reconstruction("ae", apollo, space.decode_tsdf(space.encode(apollo)), a_dims, grid)
        t0 = time.perf_counter()
        fit_z = space.fit(apollo, steps=args.fit_steps)
        fit_s = (time.perf_counter() - t0) / len(apollo)
        fit_iou2, fit_ch2 = reconstruction("fit", apollo, space.decode_tsdf(fit_z), a_dims, grid)
        pca_iou2, pca_ch2 = reconstruction("pca", apollo, pca.decode(pca.encode(apollo)), a_dims, grid)
        mean_iou2, mean_ch2 = reconstruction("mean", apollo, mean_tsdf, a_dims, grid)
        print(f"\n== 2. held-out real cars: {len(apollo)} ApolloScape models the bundled space never saw")
        per_asset_table(a_names, a_cls, {"AE IoU": ae_iou2, "AE+fit IoU": fit_iou2, "PCA IoU": pca_iou2,
                                         "mean IoU": mean_iou2, "AE cm": ae_ch2, "AE+fit cm": fit_ch2,
                                         "PCA cm": pca_ch2, "mean cm": mean_ch2})
        print(summary("bundled autoencoder (encoder)", ae_iou2, ae_ch2))
        print(summary(f"bundled AE, encoder + {args.fit_steps}-step fit", fit_iou2, fit_ch2)
              + f"  [{fit_s:.2f} s/car]")
        print(summary(f"bundled PCA-{d}", pca_iou2, pca_ch2))
        print(summary("mean TSDF of bundled training set", mean_iou2, mean_ch2))

        # A space built from ApolloScape: a fixed, class-stratified-by-sort split 55 / 12.
        order = np.random.default_rng(1234).permutation(len(apollo))
        test_idx, train_idx = np.sort(order[:N_HELD_OUT]), np.sort(order[N_HELD_OUT:])
        t0 = time.perf_counter()
        from augkit.shape.autoencoder import AutoencoderConfig

        a_space = build_space(apollo[train_idx], [a_names[i] for i in train_idx], [a_cls[i] for i in train_idx],
                              a_dims[train_idx], grid, AutoencoderConfig(steps=args.ae_steps), seed=0, progress=False)
        train_s_apollo = time.perf_counter() - t0
        a_pca = fit_pca(apollo[train_idx], d)
        te, te_dims = apollo[test_idx], a_dims[test_idx]
        r_ae = reconstruction("ae", te, a_space.decode_tsdf(a_space.encode(te)), te_dims, grid)
        r_fit = reconstruction("fit", te, a_space.decode_tsdf(a_space.fit(te, steps=args.fit_steps)), te_dims, grid)
        r_pca = reconstruction("pca", te, a_pca.decode(a_pca.encode(te)), te_dims, grid)
        r_mean = reconstruction("mean", te, np.repeat(apollo[train_idx].mean(0, keepdims=True), len(te), 0), te_dims, grid)
        r_ae_tr = reconstruction("ae", apollo[train_idx], a_space.decode_tsdf(a_space.latents), a_dims[train_idx], grid)
        print(f"\n== 3. space built from ApolloScape: trained on {len(train_idx)} ({args.ae_steps} steps, "
              f"{train_s_apollo:.0f} s), tested on {len(test_idx)} held out")
        per_asset_table([a_names[i] for i in test_idx], [a_cls[i] for i in test_idx],
                        {"AE IoU": r_ae[0], "AE+fit IoU": r_fit[0], "PCA IoU": r_pca[0], "mean IoU": r_mean[0],
                         "AE cm": r_ae[1], "AE+fit cm": r_fit[1], "PCA cm": r_pca[1], "mean cm": r_mean[1]})
        print(summary("Apollo autoencoder, held out", *r_ae))
        print(summary(f"Apollo AE + {args.fit_steps}-step fit, held out", *r_fit))
        print(summary(f"Apollo PCA-{d}, held out", *r_pca))
        print(summary("mean TSDF of the 55, held out", *r_mean))
        print(summary("Apollo autoencoder, its training 55", *r_ae_tr))
        a_c, a_r = a_space.cap()
        a_share, a_empty = smooth_share(a_space.decode_tsdf(sample_cap(a_c, a_r, 200, rng)), grid, a_space.class_dims("all"))
        print(f"  Apollo space smoothness: cap (radius {np.degrees(a_r):.0f} deg), 200 latents: {100 * a_share:.1f} % good"
              + (f" ({a_empty} empty)" if a_empty else ""))
        print(summary("bundled autoencoder, same 12", ae_iou2[test_idx], ae_ch2[test_idx]))
        print(summary("bundled AE + fit, same 12", fit_iou2[test_idx], fit_ch2[test_idx]))

    # ---------------------------------------------------------------- smoothness
    print(f"\n== 4. smoothness of the bundled space (non-empty and largest piece >= 95 % of the surface)")
    dims_all = space.class_dims("all")
    med = list(space.medians)
    paths = np.concatenate([slerp(space.medians[a], space.medians[b], np.linspace(0, 1, 20))
                            for i, a in enumerate(med) for b in med[i + 1:]])
    centre, radius = space.cap()
    cap = sample_cap(centre, radius, 200, rng)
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
        (f"AE slerps, {len(med) * (len(med) - 1) // 2} median pairs x 20", space.decode_tsdf(paths)),
        (f"AE cap (radius {np.degrees(radius):.0f} deg), 200", space.decode_tsdf(cap)),
        (f"PCA-{d} one coefficient at +-2 sigma, {len(axis)}", pca.decode(axis)),
        (f"PCA-{d} all coefficients +-2 sigma, 200", pca.decode(corners)),
        (f"PCA-{d} Gaussian N(0, sigma^2), 200", pca.decode(gauss)),
        (f"PCA-{d} all coefficients +-3 sigma, 200 (info)", pca.decode(1.5 * corners)),
        ("AE whole sphere, uniform, 200 (info)", space.decode_tsdf(sphere)),
    ]
    for label, tsdfs in rows:
        share, empty = smooth_share(tsdfs, grid, dims_all)
        print(f"  {label:<46s} {100 * share:6.1f} % good" + (f"   ({empty} empty)" if empty else ""))

    # ---------------------------------------------------------------- timings
    print("\n== 5. timings (this machine; wall clock)")
    tt = t_train_tsdf + t_apollo_tsdf
    if not tt and args.time_tsdf:
        sample = (train_recs[::max(1, len(train_recs) // args.time_tsdf)] + apollo_recs[:1])[:args.time_tsdf]
        tt = compute_tsdfs(sample, grid, use_cache=False)[1]
    if tt:
        print(f"  TSDF per asset (2 worker processes): mean {np.mean(tt):.2f} s, median {np.median(tt):.2f} s, "
              f"over {len(tt)} computed now")
    else:
        print("  TSDF per asset: all read from out/bench_cache (run with --no-cache to time them)")
    print(f"  autoencoder training, bundled space: see `make shape-space` (its summary line prints the time; "
          f"{space.config.steps} steps on {space.meta.get('n_assets')} assets)")
    if train_s_apollo is not None:
        print(f"  autoencoder training, ApolloScape space: {train_s_apollo:.0f} s for {args.ae_steps} steps on 55 assets")
    print(f"  decode + marching cubes per shape: {decode_mc_ms:.0f} ms (mean of {n_timed})")
    print(f"  total bench time: {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
