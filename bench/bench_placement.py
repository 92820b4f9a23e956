"""Placement before / after (issue 16 item 3, issue 21): support, headings, cars, cost.

Renders the bundled frames with seeds 0-9 twice in this process, with the same code:

* **old**: ``--heading-prior none --support none --placement-prior uniform`` (the paper's
  uniform rays: the tries of the code before these steps, byte for byte; see
  tests/placement/test_heading.py);
* **new**: the placement defaults (heading prior ``labels``, support test ``scan``);

both on every mesh of the library (no ``--min-mesh-quality`` gate, so the two place the same
meshes; `augkit render` at its default gate 0.5 leaves 2 of the 7 bundled meshes out)

and prints side by side:

* the share of inserted cars whose footprint the scan supports (``augkit.placement.support``
  with its default thresholds, evaluated for the old cars too; for the new ones it is the
  test they passed, so 100 % by construction: the figure says what the old placement did);
* the heading difference of each inserted car to the nearest labelled vehicle (Car, Van,
  Truck) of its frame, modulo 180 deg, against the same for the real vehicles (to the nearest
  *other* vehicle): median and share > 20 deg (frames with vehicles; in-sample: the labels
  prior is made from these same labels);
* inserted cars per frame, the reasons of the rejected tries;
* the viewpoint (alpha) histogram of the inserted cars (8 bins of 45 deg) beside the library's;
* the cost per frame of the new steps: the scene part (support map, heading prior, mesh
  eligibility; ``frame._placement_scene``), the support test of the tries (every
  ``SupportMap.evaluate`` call, timed) and the prior draw per try beside the paper's, against
  the end-to-end time of the old settings (load, depth, scene, placement, render, composite,
  write; in-process, as bench_render's 'end to end, one thread').

and writes ``docs/placement_rejections.png``: the bird's-eye view of every frame with the scan
(road returns grey, returns above the road dark), the labelled boxes, and the footprints of the
new placement's rejected tries coloured by reason, over seeds 0-9.

Mesh library: ``$AUGKIT_BENCH_MESHLIB``, else ``out/demo/augmented/MESHLIB`` (``make demo``)
when it exists, else one built here by ``build-dataset --num-cars 0`` on the bundled frames
(~30 s). A few minutes on 2 cores.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

SEEDS = range(10)
VEHICLES = ("Car", "Van", "Truck")


def _library(tmp: Path) -> Path:
    env = os.environ.get("AUGKIT_BENCH_MESHLIB")
    if env:
        return Path(env)
    demo = REPO / "out" / "demo" / "augmented" / "MESHLIB"
    if (demo / "index.jsonl").is_file():
        return demo
    from augkit.augment import AugmentConfig
    from augkit.build import build_dataset
    from augkit.resources import bundled_kitti_root

    print("building the mesh library (build-dataset --num-cars 0) ...", flush=True)
    build_dataset(
        bundled_kitti_root(), tmp / "build", cfg=AugmentConfig(num_cars=0), progress=False, echo=lambda m: None
    )
    return tmp / "build" / "MESHLIB"


def _configs():
    from augkit.augment import AugmentConfig
    from augkit.placement import PlacementConfig, SupportConfig

    old = AugmentConfig(
        placement=PlacementConfig(heading_prior="none", placement_prior="uniform", support=SupportConfig(mode="none"))
    )
    return {"old": old, "new": AugmentConfig()}


def _run(name, cfg, lib, root, tmp, frames, evaluate_clock):
    """Records and per-stage timings of every (seed, frame), in-process."""
    from augkit.augment import dataset as D

    out = tmp / f"out_{name}"
    out.mkdir()
    D._init_worker(lib, cfg, str(root), str(out), 0, None, False, None)
    recs, e2e, stages = [], [], Counter()
    from tqdm import tqdm

    D._STATE["seed"] = 99  # warm-up: GL context, mesh uploads, the dataset's vehicles
    for fid in frames:
        D.process_frame(fid)
    for seed in tqdm(SEEDS, desc=f"{name}: seeds", leave=False):
        D._STATE["seed"] = seed
        for fid in frames:
            t = {}
            evaluate_clock["calls_before"] = evaluate_clock["calls"]
            t0 = time.perf_counter()
            rec = D.process_frame(fid, timings=t)
            e2e.append(time.perf_counter() - t0)
            stages.update(t)
            recs.append(rec)
            for sub, ext in D._OUTPUTS:
                (out / "training" / sub / f"{fid}.{ext}").unlink(missing_ok=True)
    return recs, np.array(e2e), stages


def _heading_diffs(recs, labels):
    """Inserted cars: |ry - nearest labelled vehicle| mod 180 (deg); real: to the nearest other vehicle."""
    from augkit.placement.heading import heading_difference_deg

    ins = []
    for r in recs:
        veh = labels[r["frame"]]
        if not len(veh):
            continue
        ins += [float(heading_difference_deg(c["box"][6], veh).min()) for c in r["cars"]]
    real = []
    for fid, veh in labels.items():
        for k in range(len(veh)):
            others = np.delete(veh, k)
            if len(others):
                real.append(float(heading_difference_deg(veh[k], others).min()))
    return np.array(ins), np.array(real)


def _support_maps(recs, frames_data, cfg):
    from augkit.placement import GroundPlane
    from augkit.placement.support import SupportMap, image_fov_deg, scanner_origin

    maps = {}
    for r in recs:
        key = (r["seed"], r["frame"])
        f, pts = frames_data[r["frame"]]
        g = r["ground"]
        plane = GroundPlane(tuple(g["normal"]), g["offset"], g["source"])
        real = f.labels.type != "DontCare"
        maps[key] = SupportMap(
            pts,
            plane,
            scanner_origin(f.calib),
            image_fov_deg(f.calib.P2, f.image_size),
            cfg.placement.support,
            labelled_boxes=f.labels.boxes[real],
        )
    return maps


def _reason_kind(reason: str) -> str:
    if reason.startswith("behind an obstacle"):
        return "behind an obstacle (support)"
    if reason.startswith("ground support"):
        return "ground support (support)"
    if reason.startswith("off the road mask"):
        return "off the road mask"
    if "scene LIDAR points inside" in reason:
        return "LIDAR points inside the box"
    if "nearer scene depth" in reason:
        return "nearer scene depth over the 2D box"
    if reason.startswith("truncated"):
        return "truncated / outside the image"
    if reason.startswith("exact"):
        return "exact tests after rendering"
    if "overlaps" in reason:
        return "BEV overlap"
    return reason.split(" ")[0] if reason[:1].isdigit() else " ".join(reason.split()[:2])


def _picture(recs, frames_data, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from augkit.geometry import box_to_corners

    colours = {
        "behind an obstacle (support)": "#d62728",
        "ground support (support)": "#ff7f0e",
        "LIDAR points inside the box": "#1f77b4",
    }
    fids = sorted(frames_data)
    fig, axs = plt.subplots(1, len(fids), figsize=(4.0 * len(fids), 6.2))
    for ax, fid in zip(axs, fids):
        f, p = frames_data[fid]
        rr = [r for r in recs if r["frame"] == fid]
        g = rr[0]["ground"]
        h = p @ np.asarray(g["normal"]) + g["offset"]
        m = (p[:, 2] > 0) & (p[:, 2] < 50) & (np.abs(p[:, 0]) < 25)
        road, above = m & (np.abs(h) < 0.15), m & (h > 0.3) & (h < 2.5)
        ax.scatter(p[road, 0], p[road, 2], s=0.15, c="0.78", linewidths=0, rasterized=True)
        ax.scatter(p[above, 0], p[above, 2], s=0.15, c="0.25", linewidths=0, rasterized=True)
        counts = Counter()
        for r in rr:
            for j in r["rejected"]:
                kind = _reason_kind(j["reason"])
                if kind not in colours:
                    continue
                counts[kind] += 1
                c = box_to_corners(np.array(j["box"]))[:4][:, [0, 2]]
                ax.add_patch(Polygon(c, closed=True, fill=False, ec=colours[kind], lw=0.7, alpha=0.8))
            for c in r["cars"]:
                q = box_to_corners(np.array(c["box"]))[:4][:, [0, 2]]
                ax.add_patch(Polygon(q, closed=True, fill=True, fc="#2ca02c", ec="#1a601a", lw=0.6, alpha=0.5))
        for k in np.nonzero(f.labels.type != "DontCare")[0]:
            q = box_to_corners(f.labels.boxes[k])[:4][:, [0, 2]]
            ax.add_patch(Polygon(q, closed=True, fill=False, ec="k", lw=1.2))
        ax.set_xlim(-25, 25)
        ax.set_ylim(0, 50)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        n_acc = sum(len(r["cars"]) for r in rr)
        ax.set_title(
            f"{fid}: {n_acc} accepted\n" + "\n".join(f"{counts[k]} {k.split(' (')[0]}" for k in colours), fontsize=8
        )
    axs[0].set_ylabel("z (m)")
    handles = [plt.Line2D([], [], color=c, lw=2, label=k) for k, c in colours.items()]
    handles += [
        plt.Line2D([], [], color="#2ca02c", lw=6, alpha=0.5, label="accepted (new)"),
        plt.Line2D([], [], color="k", lw=1.2, label="labelled objects"),
        plt.Line2D([], [], color="0.78", marker=".", lw=0, label="road returns"),
        plt.Line2D([], [], color="0.25", marker=".", lw=0, label="returns 0.3-2.5 m above the road"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(
        "Rejected footprints of the new placement (bird's-eye, camera at the origin), bundled frames, seeds 0-9",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.08, 1, 0.97))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    from augkit.augment import frame as F
    from augkit.augment.meshlib import MeshLibrary
    from augkit.kitti import list_frames, load_frame, resolve_root
    from augkit.placement import support as S
    from augkit.resources import bundled_kitti_root

    tmp = Path(tempfile.mkdtemp(prefix="bench_placement_"))
    root = resolve_root(bundled_kitti_root())
    lib_dir = _library(tmp)
    lib = MeshLibrary(lib_dir)  # ungated (min_quality 0): old and new place the same meshes
    lib.validate()
    frames = list_frames(root)
    frames_data = {}
    labels = {}
    for fid in frames:
        f = load_frame(root, fid)
        frames_data[fid] = (f, f.calib.velo_to_rect(f.points_velo))
        k = np.isin(f.labels.type, VEHICLES)
        labels[fid] = f.labels.rotation_y[k]

    # time every support evaluation (the per-try part of the support test)
    clock = {"calls": 0, "seconds": 0.0, "calls_before": 0}
    orig = S.SupportMap.evaluate

    def timed(self, box):
        t0 = time.perf_counter()
        out = orig(self, box)
        clock["seconds"] += time.perf_counter() - t0
        clock["calls"] += 1
        return out

    S.SupportMap.evaluate = timed
    cfgs = _configs()
    res = {}
    for name, cfg in cfgs.items():
        c0, s0 = clock["calls"], clock["seconds"]
        recs, e2e, stages = _run(name, cfg, lib, root, tmp, frames, clock)
        res[name] = dict(
            recs=recs, e2e=e2e, stages=stages, eval_calls=clock["calls"] - c0, eval_s=clock["seconds"] - s0
        )
    S.SupportMap.evaluate = orig

    n_runs = len(SEEDS) * len(frames)
    load = os.getloadavg()[0]
    print(
        f"library {lib_dir} ({len(lib)} meshes); bundled frames {', '.join(frames)}, seeds 0-9 "
        f"({n_runs} frame renders per setting); load average {load:.1f} on {os.cpu_count()} cores"
    )
    print(
        "old = --heading-prior none --support none --placement-prior uniform; new = the placement defaults; "
        "both draw from every mesh of the library (no --min-mesh-quality gate: the same meshes for both)\n"
    )

    maps = _support_maps(res["new"]["recs"] + res["old"]["recs"], frames_data, cfgs["new"])
    rows = []

    def row(label, a, b):
        rows.append((label, a, b))

    sup = {}
    for name in ("old", "new"):
        ok, tot = 0, 0
        for r in res[name]["recs"]:
            sm = maps[(r["seed"], r["frame"])]
            for c in r["cars"]:
                tot += 1
                ok += sm.reason(sm.evaluate(c["box"])) == ""
        sup[name] = (ok, tot)
    row(
        "inserted cars whose footprint the scan supports",
        f"{sup['old'][0]}/{sup['old'][1]} = {sup['old'][0] / max(sup['old'][1], 1):.0%}",
        f"{sup['new'][0]}/{sup['new'][1]} = {sup['new'][0] / max(sup['new'][1], 1):.0%}",
    )
    # the test where the real vehicles stand (seed 0's plane; their own returns are a labelled object's)
    ok_real, n_real = 0, 0
    for r in res["new"]["recs"]:
        if r["seed"] != 0:
            continue
        f, _ = frames_data[r["frame"]]
        sm = maps[(0, r["frame"])]
        for k in np.flatnonzero(np.isin(f.labels.type, VEHICLES)):
            n_real += 1
            ok_real += sm.reason(sm.evaluate(f.labels.boxes[k])) == ""
    row("  real vehicles' footprints the test accepts", f"{ok_real}/{n_real}", "(same test)")
    hd = {name: _heading_diffs(res[name]["recs"], labels) for name in ("old", "new")}
    real = hd["old"][1]
    for name in ("old", "new"):
        ins = hd[name][0]
        hd[name] = (
            float(np.median(ins)) if len(ins) else float("nan"),
            float((ins > 20).mean()) if len(ins) else float("nan"),
            len(ins),
        )
    row("heading diff. to nearest labelled vehicle, median (deg)", f"{hd['old'][0]:.1f}", f"{hd['new'][0]:.1f}")
    row("  share > 20 deg", f"{hd['old'][1]:.0%} of {hd['old'][2]}", f"{hd['new'][1]:.0%} of {hd['new'][2]}")
    row(
        "  real vehicles (to the nearest other one): median, share > 20",
        f"{np.median(real):.1f} deg, {(real > 20).mean():.0%} of {len(real)}",
        "(same labels)",
    )
    for name in ("old", "new"):
        rs = res[name]["recs"]
        res[name]["cars_pf"] = sum(len(r["cars"]) for r in rs) / len(rs)
        res[name]["aug"] = sum(r["status"] == "augmented" for r in rs)
        res[name]["tries_pf"] = sum(r["tries"] for r in rs) / len(rs)
    row("inserted cars per frame", f"{res['old']['cars_pf']:.2f}", f"{res['new']['cars_pf']:.2f}")
    row("frames augmented", f"{res['old']['aug']}/{n_runs}", f"{res['new']['aug']}/{n_runs}")
    row("tries per frame", f"{res['old']['tries_pf']:.1f}", f"{res['new']['tries_pf']:.1f}")
    excl = Counter()
    for r in res["new"]["recs"]:
        excl.update((r.get("placement") or {}).get("excluded_meshes", []))
    row(
        "meshes not drawn in a frame (viewpoint fits no heading)",
        "-",
        f"{sum(excl.values())} mesh-frames of {len(lib) * n_runs}",
    )
    w = max(len(r[0]) for r in rows)
    print(f"{'':{w}s}  {'old':>22s}  {'new':>22s}")
    for label, a, b in rows:
        print(f"{label:{w}s}  {a:>22s}  {b:>22s}")

    print("\nviewpoint histogram (alpha, 8 bins of 45 deg from -180): library | old | new")
    edges = np.linspace(-np.pi, np.pi, 9)
    lib_a = np.array([r.alpha for r in lib.records])
    for name, a in (
        ("library", lib_a),
        ("old", np.array([c["alpha"] for r in res["old"]["recs"] for c in r["cars"]])),
        ("new", np.array([c["alpha"] for r in res["new"]["recs"] for c in r["cars"]])),
    ):
        h, _ = np.histogram(np.mod(a + np.pi, 2 * np.pi) - np.pi, edges)
        print(f"  {name:8s} " + " ".join(f"{v:4d}" for v in h))

    print("\nrejected tries by reason (all seeds):")
    for name in ("old", "new"):
        c = Counter(_reason_kind(j["reason"]) for r in res[name]["recs"] for j in r["rejected"])
        print(f"  {name}: " + "; ".join(f"{k} {v}" for k, v in c.most_common(8)))

    # -- cost of the new steps ------------------------------------------------------------------
    from augkit.augment.dataset import dataset_vehicles
    from augkit.placement import GroundPlane

    cfg = cfgs["new"]
    veh = dataset_vehicles(root, cfg)
    scene_ms = []
    for fid in frames:
        f, pts = frames_data[fid]
        g = res["new"]["recs"][frames.index(fid)]["ground"]
        plane = GroundPlane(tuple(g["normal"]), g["offset"], g["source"])
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            F._placement_scene(f, lib, cfg, plane, pts, veh, {})
            best = min(best, time.perf_counter() - t0)
        scene_ms.append(best * 1e3)
    eval_ms = res["new"]["eval_s"] / n_runs * 1e3
    # the prior draw per try beside the paper's (same mesh, frame 000004)
    from augkit.placement import PlacementConfig, draw_placement, sample_placement
    from augkit.placement.heading import frame_heading_prior

    f, _ = frames_data["000004"]
    plane = GroundPlane((0.0, -1.0, 0.0), 1.65, "height")
    m = lib.choice(0)
    fov = tuple(np.radians(S.image_fov_deg(f.calib.P2, f.image_size)))
    hp = frame_heading_prior("labels", f.labels, None, fov, spread_deg=5.0, perturb_deg=10.0).for_mesh(m.alpha)
    pc = PlacementConfig()
    n, t_old, t_new = 400, np.inf, np.inf
    rng = np.random.default_rng(0)
    for _ in range(5):  # alternating rounds, the fastest of each (the least disturbed by other load)
        t0 = time.perf_counter()
        for _ in range(n):
            sample_placement(m, plane, f.calib.P2, f.image_size, pc, rng=rng)
        t_old = min(t_old, (time.perf_counter() - t0) / n)
        t0 = time.perf_counter()
        for _ in range(n):
            draw_placement(m, plane, f.calib.P2, f.image_size, pc, rng=rng, heading=hp, heading_source="labels")
        t_new = min(t_new, (time.perf_counter() - t0) / n)
    draw_ms = max(t_new - t_old, 0.0) * res["new"]["tries_pf"] * 1e3
    total = float(np.mean(scene_ms)) + eval_ms + draw_ms
    e2e_old, e2e_new = res["old"]["e2e"].mean() * 1e3, res["new"]["e2e"].mean() * 1e3
    print("\ncost per frame of the new steps (ms):")
    print(
        f"  scene: support map + heading prior + eligible meshes   {np.mean(scene_ms):6.2f}  "
        f"(per frame {', '.join(f'{v:.1f}' for v in scene_ms)}; fastest of 5)"
    )
    print(f"  support test of the tries ({res['new']['eval_calls'] / n_runs:.1f} evaluations a frame)   {eval_ms:6.2f}")
    print(
        f"  prior draw vs the paper's ({(t_new - t_old) * 1e6:.1f} us a try x {res['new']['tries_pf']:.1f} tries)"
        f"      {draw_ms:6.2f}"
    )
    print(
        f"  together {total:.2f} ms = {total / e2e_old:.1%} of the old settings' end-to-end {e2e_old:.1f} ms/frame "
        f"(in-process, one thread; new settings {e2e_new:.1f} ms/frame: fewer tries a frame)"
    )
    for name in ("old", "new"):
        st = res[name]["stages"]
        print(
            f"  {name} stages (ms/frame): "
            + ", ".join(
                f"{k} {st[k] / n_runs * 1e3:.1f}"
                for k in ("load", "depth_completion", "scene", "placement", "render", "composite", "write")
                if k in st
            )
        )
    out_png = REPO / "docs" / "placement_rejections.png"
    _picture(res["new"]["recs"], frames_data, out_png)
    print(f"\nwrote {out_png.relative_to(REPO)}")
    summary = {
        "support": sup,
        "heading": hd,
        "real_heading": [float(np.median(real)), float((real > 20).mean())],
        "cars_per_frame": {k: res[k]["cars_pf"] for k in res},
        "cost_ms": total,
        "e2e_old_ms": e2e_old,
    }
    (tmp / "summary.json").write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
