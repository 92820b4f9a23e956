"""Do inserted cars look like the real cars of the same frames? Statistics and a realism critic,
for the previous code and this code side by side.

For the bundled frames and seeds 0..N-1 (default 10) this runs the whole user chain twice:

* **previous**: the code of ``$AUGKIT_REALISM_BASELINE`` (default ``f83e0e4``, the last commit
  before the realism work), checked out as a temporary ``git worktree`` (needs the git history:
  a clone, not an sdist); ``build-dataset`` (seed 0) then ``render`` with seeds 1..N-1 on that
  library, each with that code's defaults;
* **new**: the same with this checkout's defaults.

and measures every car with the same definitions, written here (not imported from the code
under test, so the figures are an outside reference to it):

* **real cars**: the labelled ``Car`` objects of the *source* frames that are untruncated,
  occlusion <= 1 and >= 25 px tall (the issue's selection), measured in the source image;
* **inserted cars**: every new label line of every augmented frame, measured in the augmented
  image, with its own rendered mask (``mask_2``).

Statistics of a car with projected 3D box ``B`` (the 8 corners through ``P2``, clipped to the
image), height ``h`` px, grey image ``G`` (BT.601 luma, 0..255):

(a) **contact shadow**: mean of ``G`` over the strip ``[y2 - 0.1 h, y2)`` at the box's bottom
    edge, middle 80 % of its width, over the mean of the road strip ``[y2 + 1, y2 + 1 + 0.1 h)``
    just below it (the issue's measure; ~1.0 = no shadow);
(b) **edge sharpness**: ``E|grad(G * g_0.7)| / E|grad(G * g_2.0)|`` (gradient magnitude at a
    fine over a coarse Gaussian scale) on the car's strongest edges: the 10 % of pixels of its
    box (grown by 3 px) with the largest coarse gradient — its outline against the scene and
    its inner edges. It falls when edges are blurred and does not depend on their contrast; it
    needs no mask, so real and inserted cars are measured alike (real cars have no exact one);
(c) **brightness**: median ``G`` inside the car's mask (eroded by 2 px) over the median of the
    road strip of (a);
(d) **texels per pixel**: linear texture density, source depth / target depth (the texture
    is the source image's pixels: 1 at the source depth, 0.5 = magnified 2x); 1 for real cars.

**Realism critic**: logistic regression (L2, standardised features; numpy, no sklearn) on 12
statistics of each car's crop (the four above, plus mean / std / high-pass noise of ``G`` in
the crop, saturation, the crop's RGB means over the road's, and box height), leave-one-frame-out
cross-validation (a frame's cars are never in the training fold that scores them); the AUC of
the out-of-fold scores, real vs inserted (0.5 = indistinguishable), with a bootstrap 90 %
interval. With 6 real cars in the bundled frames (8 at >= 20 px, which the critic uses) the
interval is wide: read it as a direction, not a figure to the second decimal.

Usage: ``python bench/bench_realism.py [N_SEEDS] [--keep DIR] [--grid PNG] [--only new|previous]``.
About 4-6 minutes on 2 cores. ``--grid`` writes the docs picture: for one seed, every inserted
car as source crop | augmented crop (previous) | augmented crop (new), 2x, nearest.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BASELINE = os.environ.get("AUGKIT_REALISM_BASELINE", "f83e0e4")


# ----------------------------------------------------------------------------- running the chain
def _augkit(code_root: Path, *args: str) -> None:
    """``augkit ARGS`` with the code of ``code_root`` (this interpreter's packages)."""
    cmd = [
        sys.executable,
        "-c",
        f"import sys; sys.path.insert(0, {str(code_root)!r}); from cli.main import main; main()",
        *args,
    ]
    env = dict(os.environ, PYTHONPATH=str(code_root))
    r = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if r.returncode:
        raise SystemExit(f"augkit {' '.join(args)} failed ({code_root}):\n{r.stderr[-2000:]}")


def run_chain(code_root: Path, kitti: Path, out: Path, seeds: list[int]) -> dict[int, Path]:
    """build-dataset (first seed, which builds the library) + render (the other seeds) -> {seed: OUT}."""
    outs = {}
    first = out / f"seed{seeds[0]}"
    _augkit(
        code_root,
        "build-dataset",
        "--kitti",
        str(kitti),
        "--out",
        str(first),
        "--num-cars",
        "3",
        "--seed",
        str(seeds[0]),
    )
    outs[seeds[0]] = first
    for s in seeds[1:]:
        o = out / f"seed{s}"
        _augkit(
            code_root,
            "render",
            "--kitti",
            str(kitti),
            "--meshes",
            str(first / "MESHLIB"),
            "--out",
            str(o),
            "--num-cars",
            "3",
            "--seed",
            str(s),
        )
        outs[s] = o
    return outs


# ----------------------------------------------------------------------------- statistics
def _grey(rgb: np.ndarray) -> np.ndarray:
    rgb = rgb.astype(np.float64)
    return 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]


def projected_box(box7, P2, image_size) -> np.ndarray | None:
    """(x1, y1, x2, y2) of the 8 corners of a KITTI box through P2, clipped to the image (written
    here from the definition: corners of [-l/2, l/2] x [-h, 0] x [-w/2, w/2] turned by R_y(ry))."""
    x, y, z, h, w, l, ry = map(float, box7)
    xs, ys, zs = np.meshgrid([-l / 2, l / 2], [-h, 0.0], [-w / 2, w / 2], indexing="ij")
    c = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], 1)
    R = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    pts = c @ R.T + [x, y, z]
    if (pts[:, 2] < 0.5).any():
        return None
    uvw = np.c_[pts, np.ones(8)] @ np.asarray(P2).T
    uv = uvw[:, :2] / uvw[:, 2:]
    W, H = image_size
    b = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
    b[[0, 2]] = b[[0, 2]].clip(0, W - 1)
    b[[1, 3]] = b[[1, 3]].clip(0, H - 1)
    return b if b[2] > b[0] and b[3] > b[1] else None


def _strips(b, H):
    x1, y1, x2, y2 = b
    h, w = y2 - y1, x2 - x1
    c0, c1 = int(round(x1 + 0.1 * w)), int(round(x2 - 0.1 * w))
    t = max(2, int(round(0.1 * h)))
    ya0, ya1 = int(round(y2)) - t, int(round(y2))
    yb0, yb1 = int(round(y2)) + 1, min(int(round(y2)) + 1 + t, H)
    if c1 - c0 < 2 or ya0 < 0 or yb1 - yb0 < 2:  # (the road strip may be cut by the image's bottom)
        return None
    return (slice(ya0, ya1), slice(c0, c1)), (slice(yb0, yb1), slice(c0, c1))


def car_stats(rgb: np.ndarray, box7, P2, mask: np.ndarray | None, texels_per_px: float) -> dict | None:
    """The statistics of the module docstring for one car, or None where the box leaves no road strip."""
    import cv2

    H, W = rgb.shape[:2]
    b = projected_box(box7, P2, (W, H))
    if b is None:
        return None
    s = _strips(b, H)
    if s is None:
        return None
    G = _grey(rgb)
    strip, road = G[s[0]], G[s[1]]
    road_m = float(np.mean(road))
    out = {
        "shadow": float(np.mean(strip)) / max(road_m, 1.0),
        "texels_per_px": float(texels_per_px),
        "height_px": float(b[3] - b[1]),
    }
    x0, y0, x1, y1 = (int(np.floor(b[0])), int(np.floor(b[1])), int(np.ceil(b[2])) + 1, int(np.ceil(b[3])) + 1)
    fine = np.hypot(*np.gradient(cv2.GaussianBlur(G, (0, 0), 0.7)))
    coarse = np.hypot(*np.gradient(cv2.GaussianBlur(G, (0, 0), 2.0)))
    win = (slice(max(y0 - 3, 0), min(y1 + 3, H)), slice(max(x0 - 3, 0), min(x1 + 3, W)))
    cw, fw = coarse[win], fine[win]
    edges = cw >= np.percentile(cw, 90)
    out["sharpness"] = float(fw[edges].mean() / max(cw[edges].mean(), 1e-6))
    if mask is not None and mask.sum() >= 30:
        m8 = mask.astype(np.uint8)
        inner = cv2.erode(m8, np.ones((5, 5), np.uint8)) > 0
        if inner.sum() >= 10:
            out["brightness"] = float(np.median(G[inner])) / max(float(np.median(road)), 1.0)
    crop = rgb[max(y0, 0) : y1, max(x0, 0) : x1].astype(np.float64)
    g = G[max(y0, 0) : y1, max(x0, 0) : x1]
    hp = g - cv2.GaussianBlur(g, (0, 0), 1.0)
    mx, mn = crop.max(-1), crop.min(-1)
    road_rgb = rgb[s[1]].reshape(-1, 3).astype(np.float64).mean(0)
    out["crop"] = {
        "mean": float(g.mean()) / max(road_m, 1.0),
        "std": float(g.std()) / max(road_m, 1.0),
        "noise": float(np.median(np.abs(hp))),
        "sat": float(np.mean((mx - mn) / np.maximum(mx, 1))),
        "rgb_over_road": (crop.reshape(-1, 3).mean(0) / np.maximum(road_rgb, 1)).tolist(),
    }
    return out


def _label_rows(path: Path):
    from augkit.kitti import read_label

    return read_label(path)


def real_cars(kitti: Path, out_any: Path, min_h: float = 25.0) -> list[dict]:
    """Stats of the real cars of the source frames (selection of the module docstring)."""
    from augkit.kitti import read_calib, read_image, read_mask

    res = []
    for lab in sorted((kitti / "training" / "label_2").glob("*.txt")):
        f = lab.stem
        L = _label_rows(lab)
        P2 = read_calib(kitti / "training" / "calib" / f"{f}.txt").P2
        img = read_image(kitti / "training" / "image_2" / f"{f}.png")
        mpath = out_any / "training" / "mask_2" / f"{f}.png"
        mask = read_mask(mpath) if mpath.exists() else None
        for k in range(len(L)):
            h = L.bbox[k, 3] - L.bbox[k, 1]
            if L.type[k] != "Car" or L.truncated[k] > 0 or L.occluded[k] > 1 or h < min_h:
                continue
            st = car_stats(img, L.boxes[k], P2, None if mask is None else mask == k + 1, 1.0)
            if st:
                st.update(frame=f, kind="real", index=k)
                res.append(st)
    return res


def inserted_cars(kitti: Path, outs: dict[int, Path]) -> list[dict]:
    from augkit.formats.manifest import read_manifest
    from augkit.formats.meshlib import read_index
    from augkit.kitti import read_calib, read_image, read_mask

    res = []
    for seed, out in outs.items():
        lib = {}
        libdir = out / "MESHLIB" if (out / "MESHLIB").exists() else outs[min(outs)] / "MESHLIB"
        for r in read_index(libdir):
            lib[r.file] = r.raw
        for fr in read_manifest(out / "manifest.jsonl"):
            m = fr.raw
            if not m.get("cars"):
                continue
            f = m["frame"]
            img = read_image(out / "training" / "image_2" / f"{f}.png")
            P2 = read_calib(out / "training" / "calib" / f"{f}.txt").P2
            mask = read_mask(out / "training" / "mask_2" / f"{f}.png")
            L = _label_rows(out / "training" / "label_2" / f"{f}.txt")
            for car in m["cars"]:
                k = car["label_index"]
                src = lib.get(car["mesh"], {}).get("box")
                tpp = float(L.location[k, 2]) / float(src[2]) if src else float("nan")
                st = car_stats(img, L.boxes[k], P2, mask == k + 1, tpp)
                if st:
                    st.update(frame=f, kind="inserted", seed=seed, index=k, mesh=car["mesh"])
                    res.append(st)
    return res


# ----------------------------------------------------------------------------- the critic
FEATURES = ("shadow", "sharpness", "brightness", "texels_per_px")


def _features(c: dict) -> list[float]:
    cr = c["crop"]
    v = [
        c.get("shadow", 1.0),
        c.get("sharpness", np.nan),
        c.get("brightness", np.nan),
        cr["mean"],
        cr["std"],
        cr["noise"],
        cr["sat"],
        *cr["rgb_over_road"],
        np.log(c["height_px"]),
    ]
    return [float(x) for x in v]


def auc(scores_pos, scores_neg) -> float:
    """Probability a real car scores above an inserted one (ties count half): the Mann-Whitney AUC."""
    a, b = np.asarray(scores_pos)[:, None], np.asarray(scores_neg)[None, :]
    return float(((a > b) + 0.5 * (a == b)).mean())


def critic_auc(real: list[dict], ins: list[dict], rng_seed: int = 0) -> tuple[float, float, float]:
    """Leave-one-frame-out AUC of the critic, and a bootstrap 90 % interval over cars."""
    cars = real + ins
    X = np.array([_features(c) for c in cars])
    X = np.where(np.isfinite(X), X, np.nanmedian(X, 0))
    y = np.array([1.0 if c["kind"] == "real" else 0.0 for c in cars])
    frames = np.array([c["frame"] for c in cars])
    score = np.zeros(len(cars))
    for f in np.unique(frames):
        te, tr = frames == f, frames != f
        if y[tr].min() == y[tr].max():  # a fold without both classes cannot train
            score[te] = 0.5
            continue
        mu, sd = X[tr].mean(0), X[tr].std(0) + 1e-9
        A = np.c_[np.ones(tr.sum()), (X[tr] - mu) / sd]
        # balance the classes (a few real cars against ~100 inserted)
        wts = np.where(y[tr] == 1, (y[tr] == 0).sum() / max((y[tr] == 1).sum(), 1), 1.0)
        w = _logreg(A, y[tr], wts)
        score[te] = np.c_[np.ones(te.sum()), (X[te] - mu) / sd] @ w
    pos, neg = score[y == 1], score[y == 0]
    a = auc(pos, neg)
    rng = np.random.default_rng(rng_seed)
    boot = [auc(rng.choice(pos, len(pos)), rng.choice(neg, len(neg))) for _ in range(2000)]
    return a, float(np.percentile(boot, 5)), float(np.percentile(boot, 95))


def _logreg(X, y, wts, lam=1.0, iters=100):
    """Weighted L2 logistic regression by Newton's method (X standardised, bias column first)."""
    w = np.zeros(X.shape[1])
    reg = lam * np.diag(np.r_[0, np.ones(len(w) - 1)])
    for _ in range(iters):
        p = 1 / (1 + np.exp(-np.clip(X @ w, -30, 30)))
        g = X.T @ (wts * (p - y)) + reg @ w
        Hs = X.T @ (X * (wts * p * (1 - p))[:, None]) + reg
        step = np.linalg.solve(Hs, g)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return w


# ----------------------------------------------------------------------------- report
def _summary(vals) -> str:
    v = np.asarray([x for x in vals if np.isfinite(x)])
    if not len(v):
        return "—"
    q = np.percentile(v, [0, 25, 50, 75, 100])
    return f"{q[2]:.3f} [{q[1]:.3f}, {q[3]:.3f}] ({q[0]:.2f}–{q[4]:.2f}, n={len(v)})"


def _inside(vals, real_vals) -> str:
    v = np.asarray([x for x in vals if np.isfinite(x)])
    r = np.asarray([x for x in real_vals if np.isfinite(x)])
    if not len(v) or not len(r):
        return "—"
    return f"{np.mean((v >= r.min()) & (v <= r.max())):.0%}"


def report(real, versions: dict[str, list[dict]]) -> str:
    lines = [
        "| statistic | real cars: median [IQR] (range, n) | "
        + " | ".join(f"{k}: median [IQR] (range, n) | {k}: inside real range" for k in versions)
        + " |",
        "|---|---|" + "---|---|" * len(versions),
    ]
    for f in FEATURES:
        rv = [c.get(f, np.nan) for c in real]
        row = [f, _summary(rv)]
        for cars in versions.values():
            vv = [c.get(f, np.nan) for c in cars]
            row += [_summary(vv), _inside(vv, rv)]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def grid(kitti: Path, outs_by_version: dict[str, dict[int, Path]], seed: int, path: Path) -> None:
    """Source crop | augmented crops of every version, 2x nearest, one row per inserted car of ``seed``."""
    import cv2

    from augkit.kitti import read_calib, read_image

    rows = []
    for name, outs in outs_by_version.items():
        out = outs[seed]
        for line in open(out / "manifest.jsonl"):
            m = json.loads(line)
            f = m["frame"]
            src = read_image(kitti / "training" / "image_2" / f"{f}.png")
            aug = read_image(out / "training" / "image_2" / f"{f}.png")
            P2 = read_calib(kitti / "training" / "calib" / f"{f}.txt").P2
            for car in m.get("cars", []):
                b = projected_box(car["box"], P2, (src.shape[1], src.shape[0]))
                if b is None:
                    continue
                pad = 0.25 * (b[3] - b[1]) + 6
                x0, y0 = int(max(b[0] - pad, 0)), int(max(b[1] - pad, 0))
                x1, y1 = int(min(b[2] + pad, src.shape[1])), int(min(b[3] + pad, src.shape[0]))
                a, s = aug[y0:y1, x0:x1], src[y0:y1, x0:x1]
                pair = np.concatenate([s, np.full((s.shape[0], 4, 3), 255, np.uint8), a], 1)
                pair = cv2.resize(pair, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
                cv2.putText(
                    pair,
                    f"{name} {f} {car['mesh'].split('/')[-1]} z={car['box'][2]:.0f}m",
                    (4, 14),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.45,
                    (255, 255, 0),
                    1,
                    cv2.LINE_AA,
                )
                rows.append(pair)
    if not rows:
        return
    W = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 4), (0, W - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    img = np.concatenate(rows, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])


def main(argv=None) -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("n_seeds", nargs="?", type=int, default=10)
    ap.add_argument("--keep", type=Path, default=None, help="write the runs here (and reuse them)")
    ap.add_argument("--grid", type=Path, default=None)
    ap.add_argument("--grid-seed", type=int, default=0)
    ap.add_argument("--only", choices=["new", "previous"], default=None)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    from augkit.resources import bundled_kitti_root

    kitti = Path(bundled_kitti_root())
    kitti = kitti.parent if kitti.name == "training" else kitti
    seeds = list(range(a.n_seeds))
    work = a.keep or Path(tempfile.mkdtemp(prefix="bench_realism_"))
    work.mkdir(parents=True, exist_ok=True)
    versions = {"previous": None, "new": REPO}
    if a.only:
        versions = {a.only: versions[a.only]}
    wt = None
    outs_by_version = {}
    try:
        for name, root in versions.items():
            vdir = work / name
            if root is None:
                wt = work / "_baseline_worktree"
                if not wt.exists():
                    subprocess.run(
                        ["git", "-C", str(REPO), "worktree", "add", "--detach", str(wt), BASELINE],
                        check=True,
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                    )
                root = wt
            done = {s: vdir / f"seed{s}" for s in seeds if (vdir / f"seed{s}" / "manifest.jsonl").exists()}
            if len(done) < len(seeds):
                print(f"running the {name} code ({root}) on {len(seeds)} seeds ...", flush=True)
                shutil.rmtree(vdir, ignore_errors=True)
                done = run_chain(root, kitti, vdir, seeds)
            outs_by_version[name] = done
        any_out = next(iter(outs_by_version.values()))[seeds[0]]
        real = real_cars(kitti, any_out)
        real_critic = real_cars(kitti, any_out, min_h=20.0)
        cars = {k: inserted_cars(kitti, v) for k, v in outs_by_version.items()}
        print(
            f"\nReal cars of the bundled frames (untruncated, occlusion <= 1, >= 25 px): {len(real)}; "
            f"inserted cars over seeds 0-{a.n_seeds - 1}: " + ", ".join(f"{k} {len(v)}" for k, v in cars.items())
        )
        print("Per frame: " + ", ".join(f"{k} {len(v) / (5 * len(seeds)):.2f} cars" for k, v in cars.items()))
        print()
        print(report(real, cars))
        print(
            "Texels per pixel (real cars: 1 by definition): share of inserted cars drawn magnified (< 1) / "
            "more than 1.33x (< 0.75): "
            + ", ".join(
                f"{k} {np.mean([c['texels_per_px'] < 1 for c in v]):.0%} / "
                f"{np.mean([c['texels_per_px'] < 0.75 for c in v]):.0%}"
                for k, v in cars.items()
            )
        )
        print(
            "\nRealism critic (logistic regression on 12 crop statistics, leave-one-frame-out; "
            f"{len(real_critic)} real cars >= 20 px): AUC real vs inserted (0.5 = indistinguishable)"
        )
        res = {}
        for k, v in cars.items():
            auc_, lo, hi = critic_auc(real_critic, v)
            res[k] = {"auc": auc_, "ci90": [lo, hi]}
            print(f"  {k:9s} AUC {auc_:.3f}  (bootstrap 90 % {lo:.3f}–{hi:.3f})")
        if a.json:
            a.json.write_text(json.dumps({"critic": res, "real": real, "inserted": cars}, indent=1, default=float))
        if a.grid:
            grid(kitti, outs_by_version, a.grid_seed, a.grid)
            print(f"wrote {a.grid}")
    finally:
        if wt is not None and a.keep is None:
            subprocess.run(
                ["git", "-C", str(REPO), "worktree", "remove", "--force", str(wt)],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        if a.keep is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
