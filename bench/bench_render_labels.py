"""Which 3D box should a new car's label get? IoU of each inserted car's mask 2D box with its
projected 3D box, on the real chain (annotate-shapes -> extract-meshes -> render).

Runs ``build_dataset`` on the bundled frames with the bundled shape space (seed 0), then
``render_dataset`` with seeds 1..N on that library, and for every inserted car that is
neither truncated nor occluded compares, at the pose it was rendered at:

* (a) the mesh's tight box (what ``augkit render`` writes), its width taken from the body
  without side mirrors (``augkit.shape.assets.body_box``; KITTI widths exclude mirrors);
* (b) the library record's ``dims_lhw`` (the source label's box the shape was decoded into);
* the projected extent of the mesh's vertices (a sanity check: the mask is the mesh);
* as a reference, KITTI's own labels of the bundled frames (cars with occluded 0, truncated 0).

Usage: ``python bench/bench_render_labels.py [N_SEEDS]`` (default 7; about a minute on 2 cores).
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _corners(lo, hi) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def main() -> None:
    import trimesh

    from augkit.augment import render_dataset
    from augkit.augment.build import build_dataset
    from augkit.geometry import box_to_corners, corners_to_box2d, iou_2d, project
    from augkit.kitti import list_frames, load_frame
    from augkit.resources import bundled_kitti_root, bundled_space_path
    from augkit.shape.assets import body_box

    n_seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 7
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

        rows = []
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

                    tight_body = proj(_corners([mi["lo"][0], mi["lo"][1], mi["zlo"]],
                                               [mi["hi"][0], mi["hi"][1], mi["zhi"]]), T[:3, :3])
                    source = proj(_corners([-l / 2, -h, -w / 2], [l / 2, 0.0, w / 2]), R)
                    label = corners_to_box2d(box_to_corners(np.array(c["box"])), P2, size)[0]
                    uv, _ = project(mi["v"] @ T[:3, :3].T + T[:3, 3], P2)
                    rows.append(dict(mesh=c["mesh"], label=iou(label), a=iou(tight_body), b=iou(source),
                                     vert=iou(np.r_[uv.min(0), uv.max(0)]),
                                     over=[(mask[0] - label[0]) / (mask[2] - mask[0]),
                                           (mask[1] - label[1]) / (mask[3] - mask[1]),
                                           (label[2] - mask[2]) / (mask[2] - mask[0]),
                                           (label[3] - mask[3]) / (mask[3] - mask[1])]))
        kitti = []
        for fid in list_frames(root):
            f = load_frame(root, fid)
            L = f.labels
            for k in np.nonzero((L.type == "Car") & (L.occluded == 0) & (L.truncated == 0))[0]:
                p = corners_to_box2d(box_to_corners(L.boxes[k]), f.calib.P2, f.image_size)[0]
                kitti.append(float(iou_2d(p[None], L.bbox[k][None])[0, 0]))

        def line(name, a):
            a = np.asarray(a)
            return f"{name:62s} {a.min():.3f}  {np.median(a):.3f}  {a.mean():.3f}  {np.mean(a > 0.9):4.0%}"

        print(f"shape space {bundled_space_path().name}; {len(index)} meshes; seeds 0..{n_seeds - 1}: "
              f"{len(rows)} inserted cars neither truncated nor occluded")
        print(f"{'IoU of the mask 2D box with the projected box':62s}   min  median  mean  >0.9")
        print(line("(a) mesh's tight box, body width without mirrors", [r["a"] for r in rows]))
        print(line("    the label render wrote (tight box incl. anything sticking out)", [r["label"] for r in rows]))
        print(line("(b) source label dims_lhw at the same pose", [r["b"] for r in rows]))
        print(line("mesh vertices' projected extent (sanity)", [r["vert"] for r in rows]))
        print(line(f"KITTI's own labels, bundled frames ({len(kitti)} cars)", kitti))
        d = np.array([r["a"] - r["b"] for r in rows])
        print(f"(a) - (b) per car: min {d.min():+.3f}, median {np.median(d):+.3f}; (a) better for "
              f"{np.mean(d >= 0):.0%} of the cars")
        ov = np.array([r["over"] for r in rows])
        print("projected label box beyond the mask box (median; left, top of width / height, right, bottom): "
              + ", ".join(f"{v:.1%}" for v in np.median(ov, 0)))
        print("per mesh: width with mirrors / body / source, length tight / source, height tight / source, "
              "lowest point above the box bottom")
        for i, rec in enumerate(index):
            mi = mesh_info(i)
            l, h, w = rec["dims_lhw"]
            ext = mi["hi"] - mi["lo"]
            print(f"  {rec['file']:22s} w {mi['wm']:.3f} / {mi['wb']:.3f} / {w:.2f}   l {ext[0]:.3f} / {l:.2f}   "
                  f"h {ext[1]:.3f} / {h:.2f}   {-mi['hi'][1] * 100:+.1f} cm")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
