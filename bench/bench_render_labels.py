"""Which 3D box should a new car's label get? IoU of each inserted car's mask 2D box with its
projected 3D box, on the real chain (annotate-shapes -> extract-meshes -> render).

Runs ``build_dataset`` on the bundled frames with the bundled shape space (seed 0), then
``render_dataset`` with seeds 1..N on that library, and for every inserted car that is
neither truncated nor occluded compares, at the pose it was rendered at:

* (a) the mesh's tight box (what ``augkit render`` writes), its width taken from the body
  without side mirrors (``augkit.shape.assets.body_box``; KITTI widths exclude mirrors);
* (b) the library record's ``dims_lhw`` (the source label's box the shape was decoded into);
* the projected extent of the mesh's vertices (a sanity check: the mask is the mesh);
* as a reference, KITTI's own labels of the bundled frames (cars with occluded 0, truncated 0);
* real car shapes at the same boxes: every ApolloScape CAD car (``../shared``; skipped when
  absent) stretched into each label box (the inserted cars' and KITTI's own), its silhouette's
  2D box (the projected extent of its vertices) against the projected box and against KITTI's
  2D box. This separates what the shapes cost from what the convention costs: KITTI's 2D boxes
  are the projections of its 3D boxes, not the boxes of the visible pixels.

Usage: ``python bench/bench_render_labels.py [N_SEEDS] [--picture PNG]`` (default 7; about a
minute on 2 cores). ``--picture`` draws KITTI cars of the bundled frames (their 2D box red,
their projected 3D box green) beside inserted cars (visible mask box blue, projected box green).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402


def _corners(lo, hi) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _crop(img, box3d, box2d, P2, colour2d, height=150):
    """Crop around a car, upscaled to ``height`` px, its projected 3D box (green) and a 2D box."""
    import cv2

    from augkit.geometry import box_to_corners, project

    uv, _ = project(box_to_corners(box3d), P2)
    x0 = int(max(0, min(uv[:, 0].min(), box2d[0]) - 6))
    y0 = int(max(0, min(uv[:, 1].min(), box2d[1]) - 6))
    x1 = int(min(img.shape[1], max(uv[:, 0].max(), box2d[2]) + 6))
    y1 = int(min(img.shape[0], max(uv[:, 1].max(), box2d[3]) + 6))
    s = height / (y1 - y0)
    c = cv2.resize(img[y0:y1, x0:x1], None, fx=s, fy=s, interpolation=cv2.INTER_LINEAR)
    q = lambda p: (int(round((p[0] - x0) * s)), int(round((p[1] - y0) * s)))  # noqa: E731
    for a, b in [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]:
        cv2.line(c, q(uv[a]), q(uv[b]), (0, 220, 0), 1, cv2.LINE_AA)
    cv2.rectangle(c, q(box2d[:2]), q(box2d[2:]), colour2d, 2)
    return c


def _picture(path: Path, root, outs) -> None:
    """KITTI's 2D boxes are its projected 3D boxes; an inserted car's mask box is smaller."""
    import cv2

    from augkit.io import atomic_path
    from augkit.kitti import load_frame, read_label

    tiles = []
    for fid, k in (("000008", 3), ("000008", 5), ("000002", 1), ("000008", 1)):
        f = load_frame(root, fid)
        tiles.append(
            _crop(
                np.ascontiguousarray(f.image[..., ::-1]), f.labels.boxes[k], f.labels.bbox[k], f.calib.P2, (0, 0, 230)
            )
        )
    n_new, seen = 0, set()
    for out in outs:
        for line in (out / "manifest.jsonl").read_text().splitlines():
            rec = json.loads(line)
            for c in rec["cars"]:
                if (
                    n_new < 3
                    and c["truncated"] == 0
                    and c["occluded_fraction"] == 0
                    and c["mesh"] not in seen
                    and c["bbox"][3] - c["bbox"][1] > 40
                ):
                    seen.add(c["mesh"])
                    img = cv2.imread(str(out / "training" / "image_2" / f"{rec['frame']}.png"))
                    P2 = load_frame(out, rec["frame"]).calib.P2
                    lab = read_label(out / "training" / "label_2" / f"{rec['frame']}.txt")
                    tiles.append(_crop(img, lab.boxes[c["label_index"]], np.array(c["bbox"]), P2, (230, 90, 0)))
                    n_new += 1
    gap = np.full((150, 6, 3), 255, np.uint8)
    row = np.concatenate([x for t in tiles for x in (t, gap)][:-1], 1)
    scale = min(1.0, 1300 / row.shape[1])
    row = cv2.resize(row, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    with atomic_path(path) as tmp:
        cv2.imwrite(str(tmp), row, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {path} ({path.stat().st_size // 1024} kB)")


def _real_car_reference(new_boxes, kitti_boxes):
    """IoU of real CAD cars' silhouette boxes with projected boxes (see the module docstring);
    None without the ApolloScape folder."""
    from augkit.geometry import box_to_corners, corners_to_box2d, iou_2d, project
    from augkit.geometry.rotations import yaw_to_matrix
    from augkit.shape.assets import apolloscape_manifest, load_asset

    recs = apolloscape_manifest()
    if not recs:
        return None
    cars = []
    for r in recs:
        v = np.asarray(load_asset(r).vertices)  # body box centred: [-l/2, l/2] x [-h, 0] x [-w/2, w/2]
        cars.append(v / np.asarray(r.dims_lhw))

    def sil(box, P2, size):
        x, y, z, h, w, l, ry = box
        R = yaw_to_matrix(ry)
        out = []
        for vn in cars:
            uv, _ = project((vn * [l, h, w]) @ R.T + [x, y, z], P2)
            b = np.r_[uv.min(0), uv.max(0)]
            W, H = size
            out.append(np.clip(b, [0, 0, 0, 0], [W, H, W, H]))
        return np.array(out)

    def ious(a, b):
        return [float(iou_2d(a[i][None], b[None])[0, 0]) for i in range(len(a))]

    sp_new, sp_k, sk, pk = [], [], [], []
    for box, P2, size, _ in new_boxes:
        sp_new += ious(sil(box, P2, size), corners_to_box2d(box_to_corners(box), P2, size)[0])
    for box, P2, size, b2d in kitti_boxes:
        s = sil(box, P2, size)
        p = corners_to_box2d(box_to_corners(box), P2, size)[0]
        sp_k += ious(s, p)
        sk += ious(s, np.asarray(b2d))
        pk.append(float(iou_2d(p[None], np.asarray(b2d)[None])[0, 0]))
    return len(cars), sp_new, sp_k, sk, pk


def main() -> None:
    import trimesh

    from augkit.augment import render_dataset
    from augkit.build import build_dataset
    from augkit.geometry import box_to_corners, corners_to_box2d, iou_2d, project
    from augkit.kitti import list_frames, load_frame
    from augkit.resources import bundled_kitti_root, bundled_space_path
    from augkit.shape.assets import body_box

    args = sys.argv[1:]
    picture = None
    if "--picture" in args:
        i = args.index("--picture")
        picture = Path(args[i + 1])
        del args[i : i + 2]
    n_seeds = int(args[0]) if args else 7
    root = bundled_kitti_root()
    tmp = Path(tempfile.mkdtemp(prefix="bench_render_labels_"))
    try:
        base = tmp / "b"
        build_dataset(root, base, progress=False, echo=lambda m: None)
        lib = base / "MESHLIB"
        outs = [base]
        for s in range(1, n_seeds):
            render_dataset(root, lib, tmp / f"r{s}", seed=s, progress=False)
            outs.append(tmp / f"r{s}")
        index = [json.loads(line) for line in (lib / "index.jsonl").read_text().splitlines()]
        meshes = {}

        def mesh_info(i):
            if i not in meshes:
                m = trimesh.load(lib / index[i]["file"], force="mesh")
                v = np.asarray(m.vertices)
                body, (_, _, wb), wm = body_box(m)
                zc = float(v[0, 2] - np.asarray(body.vertices)[0, 2])  # body box centre in z
                meshes[i] = dict(v=v, lo=v.min(0), hi=v.max(0), zlo=zc - wb / 2, zhi=zc + wb / 2, wb=wb, wm=wm)
            return meshes[i]

        rows, rows_boxes, kitti_boxes = [], [], []
        for out in outs:
            for line in (out / "manifest.jsonl").read_text().splitlines():
                rec = json.loads(line)
                for c in rec["cars"]:
                    if c["truncated"] != 0 or c["occluded_fraction"] != 0:
                        continue
                    f = load_frame(root, rec["frame"])
                    P2, size = f.calib.P2, f.image_size
                    T = np.vstack([np.array(c["T_cam_from_obj"]), [0, 0, 0, 1]])
                    R = T[:3, :3] / np.linalg.norm(T[:3, :3], axis=0)
                    mi = mesh_info(c["mesh_index"])
                    l, h, w = index[c["mesh_index"]]["dims_lhw"]
                    mask = np.array(c["bbox"])

                    def iou(b):
                        return float(iou_2d(np.asarray(b)[None], mask[None])[0, 0])

                    def proj(cobj, M):
                        return corners_to_box2d(cobj @ M.T + T[:3, 3], P2, size)[0]

                    tight_body = proj(
                        _corners([mi["lo"][0], mi["lo"][1], mi["zlo"]], [mi["hi"][0], mi["hi"][1], mi["zhi"]]),
                        T[:3, :3],
                    )
                    source = proj(_corners([-l / 2, -h, -w / 2], [l / 2, 0.0, w / 2]), R)
                    label = corners_to_box2d(box_to_corners(np.array(c["box"])), P2, size)[0]
                    uv, _ = project(mi["v"] @ T[:3, :3].T + T[:3, 3], P2)
                    rows_boxes.append((np.array(c["box"]), P2, size, None))
                    rows.append(
                        dict(
                            mesh=c["mesh"],
                            label=iou(label),
                            a=iou(tight_body),
                            b=iou(source),
                            vert=iou(np.r_[uv.min(0), uv.max(0)]),
                            over=[
                                (mask[0] - label[0]) / (mask[2] - mask[0]),
                                (mask[1] - label[1]) / (mask[3] - mask[1]),
                                (label[2] - mask[2]) / (mask[2] - mask[0]),
                                (label[3] - mask[3]) / (mask[3] - mask[1]),
                            ],
                        )
                    )
        kitti = []
        for fid in list_frames(root):
            f = load_frame(root, fid)
            L = f.labels
            for k in np.nonzero((L.type == "Car") & (L.occluded == 0) & (L.truncated == 0))[0]:
                p = corners_to_box2d(box_to_corners(L.boxes[k]), f.calib.P2, f.image_size)[0]
                kitti.append(float(iou_2d(p[None], L.bbox[k][None])[0, 0]))
                kitti_boxes.append((L.boxes[k], f.calib.P2, f.image_size, L.bbox[k]))

        real_car = _real_car_reference(rows_boxes, kitti_boxes)
        if picture is not None:
            _picture(picture, root, outs)

        def line(name, a):
            a = np.asarray(a)
            return f"{name:62s} {a.min():.3f}  {np.median(a):.3f}  {a.mean():.3f}  {np.mean(a > 0.9):4.0%}"

        print(
            f"shape space {bundled_space_path().name}; {len(index)} meshes; seeds 0..{n_seeds - 1}: "
            f"{len(rows)} inserted cars neither truncated nor occluded"
        )
        print(f"{'IoU of the mask 2D box with the projected box':62s}   min  median  mean  >0.9")
        print(line("(a) mesh's tight box, body width without mirrors", [r["a"] for r in rows]))
        print(line("    the label render wrote (tight box incl. anything sticking out)", [r["label"] for r in rows]))
        print(line("(b) source label dims_lhw at the same pose", [r["b"] for r in rows]))
        print(line("mesh vertices' projected extent (sanity)", [r["vert"] for r in rows]))
        print(line(f"KITTI's own labels, bundled frames ({len(kitti)} cars)", kitti))
        if real_car is not None:
            n_cars, sil_proj_new, sil_proj_k, sil_kitti, proj_kitti = real_car
            print(
                f"real car shapes: {n_cars} ApolloScape CAD cars stretched into each box; silhouette 2D box "
                f"(projected vertex extent, pooled over cars and boxes)"
            )
            print(line("    vs the projected box, at the inserted cars' label boxes", sil_proj_new))
            print(line("    vs the projected box, at KITTI's labelled boxes", sil_proj_k))
            print(line("    vs KITTI's own 2D box, at KITTI's labelled boxes", sil_kitti))
            print(line("    (KITTI's projected 3D box vs KITTI's own 2D box, same cars)", proj_kitti))
        else:
            print("real car shapes: ApolloScape CAD cars not found (../shared/data/car_models); reference skipped")
        d = np.array([r["a"] - r["b"] for r in rows])
        print(
            f"(a) - (b) per car: min {d.min():+.3f}, median {np.median(d):+.3f}; (a) better for "
            f"{np.mean(d >= 0):.0%} of the cars"
        )
        ov = np.array([r["over"] for r in rows])
        print(
            "projected label box beyond the mask box (median; left, top of width / height, right, bottom): "
            + ", ".join(f"{v:.1%}" for v in np.median(ov, 0))
        )
        print(
            "per mesh: width with mirrors / body / source, length tight / source, height tight / source, "
            "lowest point above the box bottom"
        )
        for i, rec in enumerate(index):
            mi = mesh_info(i)
            l, h, w = rec["dims_lhw"]
            ext = mi["hi"] - mi["lo"]
            print(
                f"  {rec['file']:22s} w {mi['wm']:.3f} / {mi['wb']:.3f} / {w:.2f}   l {ext[0]:.3f} / {l:.2f}   "
                f"h {ext[1]:.3f} / {h:.2f}   {-mi['hi'][1] * 100:+.1f} cm"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
