"""The scan sees the inserted cars (``render --lidar resim``, docs/lidar.md): before / after.

For the bundled frames, seeds 0-9 (``AUGKIT_BENCH_SEEDS``), ``render_dataset`` with the
default ``--lidar resim``; then, per inserted car, in the input scan ("before") and the
written one ("after"):

* **behind (scanner)**: points whose ray from the velodyne origin meets the car's surface
  more than ``TOL`` (7 cm: 3 sigma of the range noise + the 1 cm hiding tolerance) before
  the point;
* **behind (camera)**: points projecting into image_2 whose ray from camera 2 meets the car
  more than ``TOL`` before them (what a depth target from the projected scan would get wrong);
* **on surface**: points within ``TOL`` of the car's first surface along their scanner ray;
* **in box**: points inside the car's label box as OpenPCDet's KITTI info builder counts
  them (camera-FOV points, ``boxes3d_kitti_camera_to_lidar`` + ``points_in_boxes_cpu``'s test).

The ray-mesh tests use :func:`augkit.augment.lidar.first_hits` (cross-checked against
trimesh's ray engine in tests/render/test_lidar_aug.py). Also: the resimulation's cost per
augmented frame (pattern estimate + rays; measured again outside the run, same code and
inputs, the poses as the manifest rounds them) and ``docs/lidar_bev.png``, a bird's-eye view of one frame's scan
before / after with
the new cars' boxes.

The mesh library is ``$AUGKIT_BENCH_MESHLIB`` if set, otherwise the toy library of
augkit/lab/toy_meshlib.py (4 cars of 26k faces). Runs in about 2 minutes on 2 cores.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402

TOL = 0.07


def openpcdet_points_in_box(points_velo, calib, box, image_size) -> int:
    """Points of the camera FOV inside a KITTI label box, as OpenPCDet's kitti info builder
    counts them (lidar box from boxes3d_kitti_camera_to_lidar; the z test and the open local
    x / y test of roiaware_pool3d's check_pt_in_box3d)."""
    from augkit.augment.lidar import rect_to_velo_exact

    pts = np.asarray(points_velo, dtype=np.float64)[:, :3]
    rect = calib.velo_to_rect(pts)
    hv = rect @ calib.P2[:, :3].T + calib.P2[:, 3]
    W, H = image_size
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = hv[:, 0] / hv[:, 2], hv[:, 1] / hv[:, 2]
    fov = (u >= 0) & (u < W) & (v >= 0) & (v < H) & (hv[:, 2] >= 0)
    x, y, z, h, w, l, ry = [float(c) for c in box]
    c = rect_to_velo_exact(np.array([[x, y, z]]), calib)[0]
    c[2] += h / 2
    rz = -(ry + np.pi / 2)
    p = pts[fov]
    if not len(p):
        return 0
    ca, sa = np.cos(-rz), np.sin(-rz)
    dx, dy = p[:, 0] - c[0], p[:, 1] - c[1]
    lx, ly = dx * ca - dy * sa, dx * sa + dy * ca
    inside = (np.abs(p[:, 2] - c[2]) <= h / 2) & (lx > -l / 2) & (lx < l / 2) & (ly > -w / 2) & (ly < w / 2)
    return int(inside.sum())


def car_figures(points_velo, calib, tris_velo, box, image_size) -> dict:
    from augkit.augment.lidar import first_hits

    p = np.asarray(points_velo, dtype=np.float64)[:, :3]
    r = np.linalg.norm(p, axis=1)
    t, _ = first_hits(np.zeros(3), p / r[:, None], tris_velo)
    A = calib.R0_rect @ calib.Tr_velo_to_cam[:, :3]
    b = calib.R0_rect @ calib.Tr_velo_to_cam[:, 3]
    cam = np.linalg.solve(A, -np.linalg.solve(calib.P2[:, :3], calib.P2[:, 3]) - b)
    hv = (p @ A.T + b) @ calib.P2[:, :3].T + calib.P2[:, 3]
    W, H = image_size
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = hv[:, 0] / hv[:, 2], hv[:, 1] / hv[:, 2]
    inimg = np.flatnonzero((hv[:, 2] > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H))
    q = p[inimg] - cam
    dq = np.linalg.norm(q, axis=1)
    tc, _ = first_hits(cam, q / dq[:, None], tris_velo)
    return {
        "behind_scanner": int((t < r - TOL).sum()),
        "behind_camera": int((tc < dq - TOL).sum()),
        "on_surface": int((np.abs(t - r) <= TOL).sum()),
        "in_box": openpcdet_points_in_box(points_velo, calib, box, image_size),
    }


def bev_picture(path, frame, after, cars, fid, seed, meshes_velo) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from augkit.augment.lidar import first_hits, rect_to_velo_exact
    from augkit.geometry import box_to_corners

    fig, axes = plt.subplots(1, 2, figsize=(12, 6.2), sharey=True)
    before = frame.points_velo
    for ax, pts, title in ((axes[0], before, "before (input scan)"), (axes[1], after, "after (--lidar resim)")):
        keep = (pts[:, 0] > -2) & (pts[:, 0] < 45) & (np.abs(pts[:, 1]) < 22)
        p = pts[keep].astype(np.float64)
        r = np.linalg.norm(p[:, :3], axis=1)
        on = np.zeros(len(p), bool)
        for m in meshes_velo:  # returns on a new car's surface (within TOL along the ray)
            t, _ = first_hits(np.zeros(3), p[:, :3] / r[:, None], m)
            on |= np.abs(t - r) <= TOL
        ax.scatter(-p[~on, 1], p[~on, 0], s=0.15, c="0.45", rasterized=True)
        ax.scatter(-p[on, 1], p[on, 0], s=1.5, c="tab:red", rasterized=True)
        for c in cars:
            corners = rect_to_velo_exact(box_to_corners(np.array(c["box"])), frame.calib)
            ring = corners[[0, 1, 2, 3, 0]]  # the bottom face
            ax.plot(-ring[:, 1], ring[:, 0], color="tab:blue", lw=1.0)
        ax.set_title(title)
        ax.set_xlabel("left <- y (m) -> right")
        ax.set_aspect("equal")
        ax.set_xlim(-22, 22)
        ax.set_ylim(-2, 45)
    axes[0].set_ylabel("x forward (m)")
    fig.suptitle(f"frame {fid}, seed {seed}: new cars' label boxes (blue), returns on their surfaces (red)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    from tqdm import tqdm

    from augkit.augment import render_dataset
    from augkit.augment.lidar import (
        LidarConfig,
        car_mesh_rect,
        estimate_pattern,
        frame_reflectance,
        rect_to_velo_exact,
        resimulate,
        scan_rng,
        source_reflectance,
    )
    from augkit.augment.meshlib import MeshLibrary
    from augkit.formats.manifest import read_manifest
    from augkit.kitti import load_frame, read_velodyne
    from augkit.resources import bundled_kitti_root

    root = bundled_kitti_root()
    tmp = Path(tempfile.mkdtemp(prefix="bench_lidar_"))
    lib_dir = os.environ.get("AUGKIT_BENCH_MESHLIB")
    if lib_dir is None:
        from augkit.lab.toy_meshlib import make_test_library

        lib_dir = make_test_library(tmp / "meshlib", 4, subdivisions=3)
    lib = MeshLibrary(lib_dir)
    by_file = {r.file: i for i, r in enumerate(lib.records)}  # the manifest names a car's mesh file
    seeds = [int(s) for s in os.environ.get("AUGKIT_BENCH_SEEDS", "0-9").split("-")]
    seeds = list(range(seeds[0], seeds[-1] + 1))
    rows, cost, cpu, cost_cars, pic, pic_score = [], [], [], [], None, -1
    for seed in tqdm(seeds, desc="seeds", unit="seed"):
        out = tmp / f"s{seed}"
        render_dataset(root, lib_dir, out, seed=seed, progress=False)
        for fr in read_manifest(out / "manifest.jsonl"):
            rec = fr.raw
            if not rec["cars"]:
                continue
            fid = rec["frame"]
            frame = load_frame(root, fid)
            after = read_velodyne(out / "training" / "velodyne" / f"{fid}.bin")
            tris, tvs = [], []
            for c in rec["cars"]:
                T = np.vstack([np.array(c["T_cam_from_obj"]), [0, 0, 0, 1]])
                tris.append(car_mesh_rect(lib.mesh(by_file[c["mesh"]]), T))
                tv = (rect_to_velo_exact(tris[-1][0], frame.calib), tris[-1][1])
                tvs.append(tv)
                b = car_figures(frame.points_velo, frame.calib, tv, c["box"], frame.image_size)
                a = car_figures(after, frame.calib, tv, c["box"], frame.image_size)
                rows.append(
                    {
                        "seed": seed,
                        "frame": fid,
                        "depth": c["box"][2],
                        "dist": float(np.linalg.norm(c["box"][:3])),
                        "occluded": c["occluded"],
                        "before": b,
                        "after": a,
                        "lidar": c["lidar"],
                    }
                )
            # the per-frame cost, measured again on the same inputs
            refl = [
                source_reflectance(lib.records[by_file[c["mesh"]]].raw) or frame_reflectance(frame)[0]
                for c in rec["cars"]
            ]
            t0, c0 = time.perf_counter(), time.process_time()
            pat, _ = estimate_pattern(frame.points_velo)
            res = resimulate(
                frame.points_velo,
                frame.calib,
                tris,
                refl,
                P2=frame.calib.P2,
                image_size=frame.image_size,
                rng=scan_rng(seed, fid),
                cfg=LidarConfig(),
                pattern=pat,
            )
            cost.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            cost_cars.append(len(tris))
            # the manifest's poses have 6 decimals: a few rays at the cars' outlines go the other way
            assert abs(len(res.points) - len(after)) <= 1e-3 * len(after), (fid, seed, len(res.points), len(after))
            score = sum(c["occluded"] == 0 for c in rec["cars"])  # the picture: most unoccluded cars, full scan
            if len(frame.points_velo) > 50_000 and (pic is None or score > pic_score):
                pic, pic_score = (frame, after, rec["cars"], fid, seed, tvs), score
    n = len(rows)
    faces = [len(lib.mesh(i).faces) for i in range(len(lib))]
    print(
        f"library: {len(lib)} meshes ({min(faces)}-{max(faces)} faces); bundled frames, seeds {seeds[0]}-{seeds[-1]}: "
        f"{n} inserted cars in {len(cost)} augmented frames; load average {os.getloadavg()[0]:.1f}"
    )

    def col(when, key):
        return np.array([r[when][key] for r in rows])

    print(f"per inserted car (TOL = {TOL} m)        before: median  max      after: median  max")
    for key, what in (
        ("behind_scanner", "behind its surface, scanner rays"),
        ("behind_camera", "behind its surface, camera-2 rays"),
        ("on_surface", "on its surface"),
        ("in_box", "in its box (OpenPCDet count)"),
    ):
        b, a = col("before", key), col("after", key)
        print(f"  {what:36s} {np.median(b):8.0f} {b.max():5d}            {np.median(a):8.0f} {a.max():5d}")
    on_b, on_a = col("before", "on_surface"), col("after", "on_surface")
    print(f"  cars with points on their surface: before {np.mean(on_b > 0):.0%}, after {np.mean(on_a > 0):.0%}")
    near = [r for r in rows if r["dist"] <= 40 and r["occluded"] < 2]
    nb = np.array([r["after"]["in_box"] for r in near])
    print(
        f"  cars within 40 m, not largely occluded: {len(near)}; OpenPCDet in-box points after: min {nb.min()}, "
        f"median {np.median(nb):.0f} (before: max {max(r['before']['in_box'] for r in near)})"
    )
    mv = np.array([r["lidar"]["moved"] for r in rows])
    rm = np.array([r["lidar"]["removed"] for r in rows])
    ad = np.array([r["lidar"]["added"] for r in rows])
    print(
        f"  manifest per car: moved median {np.median(mv):.0f}, removed (camera rays) median {np.median(rm):.0f}, "
        f"added median {np.median(ad):.0f} (max {ad.max()})"
    )
    c, u = np.array(cost), np.array(cpu)
    print(
        f"resimulation cost per augmented frame (beam-pattern estimate included; {np.mean(cost_cars):.2f} cars "
        f"per frame): CPU {np.mean(u) * 1e3:.0f} ms (median {np.median(u) * 1e3:.0f}, max {u.max() * 1e3:.0f}; "
        f"{np.sum(u) / np.sum(cost_cars) * 1e3:.0f} ms per inserted car), wall {np.mean(c) * 1e3:.0f} ms at load "
        f"{os.getloadavg()[0]:.1f}"
    )
    if pic is not None:
        dst = Path(__file__).resolve().parents[1] / "docs" / "lidar_bev.png"
        bev_picture(dst, *pic)
        print(f"wrote {dst} (frame {pic[3]}, seed {pic[4]})")
    import shutil

    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
