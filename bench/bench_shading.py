"""Contact shadow, light gain and edge sharpness of inserted cars, before / after (issue 16, items 4-5).

On the bundled frames, seeds 0-3 (``AUGKIT_BENCH_SEEDS``), every frame is augmented twice
with the same generator — the shading steps off (the previous output) and on (the
defaults) — so both hold the same cars at the same poses. Prints, for the inserted cars
and for the real cars the calibration uses (``augkit.augment.shading.real_car_boxes``):

* the contact-shadow statistic (:func:`augkit.augment.shading.contact_ratio`), median and
  10-90 % range;
* the edge spread (px) at the new cars' borders (``edge_spread`` on the mask's one-pixel
  band) against the frame's edge spread that the blur aims at;
* the shadow strengths, luma gains and blurs applied, and where the gain's source
  brightness came from;
* the time of the shading step per augmented frame (augment_frame's ``shading`` stage, and
  the calibration that runs in the scene preparation).

and writes ``docs/realism_shadow.png``: for one seed (``AUGKIT_BENCH_FIGURE_SEED``, default
0) and each augmented bundled frame, up to two inserted cars (unoccluded, at most 110 px
tall), one a row: the crop of the source frame | before | after (2x, nearest neighbour),
then the frame's real car (untruncated, occlusion <= 1) nearest in size, at the same zoom.

The calibration's default (``DEFAULT_CONTACT_RATIO``) and the figures here come from the
same five frames: **in-sample**.

The mesh library is ``$AUGKIT_BENCH_MESHLIB`` if set, otherwise ``augkit build-dataset`` on
the bundled frames is run first into a temporary folder (annotate-shapes + extract-meshes +
render, about a minute on 2 cores).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _q(v) -> str:
    v = np.asarray([x for x in v if x is not None], dtype=np.float64)
    if not len(v):
        return "   n/a"
    return f"{np.median(v):6.3f} [{np.percentile(v, 10):5.3f}, {np.percentile(v, 90):5.3f}] (n={len(v)})"


def _crop(img, box, pad=0.35, scale=2):
    import cv2

    H, W = img.shape[:2]
    x1, y1, x2, y2 = box
    w, h = x2 - x1, y2 - y1
    c0, c1 = int(max(0, x1 - pad * w)), int(min(W, x2 + pad * w))
    r0, r1 = int(max(0, y1 - pad * h)), int(min(H, y2 + 0.6 * h))
    return cv2.resize(img[r0:r1, c0:c1], None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def _grid(rows, path):
    """Rows of image tiles (RGB) with a white gap, written as PNG."""
    import cv2

    gap = 6
    lines = []
    for tiles in rows:
        h = max(t.shape[0] for t in tiles)
        padded = [
            cv2.copyMakeBorder(t, 0, h - t.shape[0], 0, gap, cv2.BORDER_CONSTANT, value=(255, 255, 255)) for t in tiles
        ]
        lines.append(np.hstack(padded))
    W = max(x.shape[1] for x in lines)
    lines = [
        cv2.copyMakeBorder(x, 0, gap, 0, W - x.shape[1], cv2.BORDER_CONSTANT, value=(255, 255, 255)) for x in lines
    ]
    from augkit.augment.png import encode_png

    Path(path).write_bytes(encode_png(np.vstack(lines)))


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    from augkit.augment import AugmentConfig, Augmenter, FrameInputs, augment_frame
    from augkit.augment.dataset import frame_rng, scene_depth_of
    from augkit.augment.meshlib import MeshLibrary
    from augkit.augment.shading import (
        ShadingConfig,
        _box2d,
        border_band,
        contact_ratio,
        edge_spread,
        luma,
        real_car_boxes,
    )
    from augkit.kitti import list_frames, load_frame
    from augkit.render import get_renderer
    from augkit.resources import bundled_kitti_root

    root = bundled_kitti_root()
    lib_dir = os.environ.get("AUGKIT_BENCH_MESHLIB")
    if lib_dir is None:
        from augkit.build import build_dataset

        tmp = Path(tempfile.mkdtemp(prefix="bench_shading_"))
        print("building a mesh library from the bundled frames (augkit build-dataset) ...", flush=True)
        # every mesh (no quality gate): the figures compare before / after on the same cars
        build_dataset(root, tmp / "b", cfg=AugmentConfig(min_mesh_quality=0.0), progress=False, echo=lambda m: None)
        lib_dir = tmp / "b" / "MESHLIB"
    lib = MeshLibrary(lib_dir)
    seeds = [int(s) for s in os.environ.get("AUGKIT_BENCH_SEEDS", "0,1,2,3").split(",")]
    fig_seed = int(os.environ.get("AUGKIT_BENCH_FIGURE_SEED", "0"))
    off = ShadingConfig(shadow="none", light_match=False, sharpness_match=False)
    on = ShadingConfig()
    frames = [load_frame(root, f) for f in list_frames(root)]
    stats = {
        k: []
        for k in (
            "ratio_before",
            "ratio_after",
            "edge_before",
            "edge_after",
            "edge_target",
            "strength",
            "gain",
            "blur",
            "real_ratio",
            "real_edge",
        )
    }
    sources: dict = {}
    t_shading, t_cal, t_blend, t_off, n_aug = 0.0, 0.0, 0.0, 0.0, 0
    rows = []
    for f in frames:
        if f.points_velo is None:
            continue
        depth, src = scene_depth_of(f, None)
        r = get_renderer(*f.image_size)
        L0 = luma(f.image)
        for k in real_car_boxes(f.labels, f.calib.P2, f.image_size):
            stats["real_ratio"].append(contact_ratio(L0, _box2d(f.labels.boxes[k], f.calib.P2, f.image_size)))
        for seed in seeds:
            res = {}
            for name, sh in (("before", off), ("after", on)):
                t = {}
                res[name] = augment_frame(
                    FrameInputs(f, depth, src),
                    Augmenter(AugmentConfig(shading=sh), lib, r),
                    rng=frame_rng(seed, f.frame_id),
                    timings=t,
                )
                if name == "after" and res[name].record["cars"]:
                    t_shading += t.get("shading", 0.0)
                    t_cal += t.get("shading_calibration", 0.0)
                    t_blend += t.get("shading_blend", 0.0)
                    n_aug += 1
                elif res[name].record["cars"]:
                    t_off += sum(v for k, v in t.items() if k in ("scene", "placement", "render", "composite"))
            a, b = res["before"], res["after"]
            if not b.record["cars"]:
                continue
            assert np.array_equal(a.mask, b.mask) and a.label_text == b.label_text
            cal = b.record["shading"]
            if seed == seeds[0]:
                stats["real_edge"].append(cal["edge_spread_px"])
            La, Lb = luma(a.image), luma(b.image)
            tiles = []
            for c in b.record["cars"]:
                sh = c["shading"]
                box = np.array(c["bbox"])
                from augkit.kitti import parse_labels

                proj = parse_labels(b.label_text).bbox[c["label_index"]]
                stats["ratio_before"].append(contact_ratio(La, proj))
                stats["ratio_after"].append(contact_ratio(Lb, proj))
                band = border_band(b.mask == c["label_index"] + 1)
                stats["edge_before"].append(edge_spread(La, band, min_edges=10))
                stats["edge_after"].append(edge_spread(Lb, band, min_edges=10))
                stats["edge_target"].append(cal["edge_spread_px"])
                stats["strength"].append(sh.get("shadow_strength"))
                stats["gain"].append(float(np.asarray(sh["gain"]) @ [0.299, 0.587, 0.114]))
                stats["blur"].append(sh["blur_sigma_px"])
                sources[sh["gain_source"]] = sources.get(sh["gain_source"], 0) + 1
                if seed == fig_seed and c["visible_px"] > 800 and c["occluded"] == 0 and box[3] - box[1] <= 110:
                    tiles.append((box[3] - box[1], [_crop(f.image, box), _crop(a.image, box), _crop(b.image, box)]))
            # the figure: up to 2 cars of the frame, each beside the frame's real car nearest in size
            reals = [
                j
                for j in range(len(f.labels))
                if f.labels.type[j] == "Car"
                and f.labels.truncated[j] == 0
                and f.labels.occluded[j] <= 1
                and 25 <= f.labels.bbox[j][3] - f.labels.bbox[j][1] <= 110
            ]
            for h, t in sorted(tiles, key=lambda x: -x[0])[:2]:
                if reals:
                    k = min(reals, key=lambda j: abs(f.labels.bbox[j][3] - f.labels.bbox[j][1] - h))
                    t = t + [_crop(f.image, f.labels.bbox[k])]
                rows.append(t)
    print(
        f"library: {lib_dir} ({len(lib)} meshes); seeds {seeds}; {n_aug} augmented frames, "
        f"{len(stats['ratio_after'])} inserted cars; load average {os.getloadavg()[0]:.1f}"
    )
    print("contact-shadow statistic (car strip / road strip luma; median [10 %, 90 %]):")
    print(f"  real cars of the frames (calibration)  {_q(stats['real_ratio'])}")
    print(f"  inserted, shading off (before)         {_q(stats['ratio_before'])}")
    print(f"  inserted, shading on (after)           {_q(stats['ratio_after'])}")
    print("edge spread at the inserted cars' borders (px):")
    print(f"  frame target (real-car boxes)          {_q(stats['edge_target'])}")
    print(f"  before                                 {_q(stats['edge_before'])}")
    print(f"  after                                  {_q(stats['edge_after'])}")
    print(
        f"applied: shadow strength {_q(stats['strength'])}; luma gain {_q(stats['gain'])}; "
        f"blur sigma {_q(stats['blur'])} px; gain source {sources}"
    )
    if n_aug:
        print(
            f"time of the shading step: {t_shading / n_aug * 1e3:.1f} ms per augmented frame, of which "
            f"{t_blend / n_aug * 1e3:.1f} ms the one-pixel soft-edge blend (the composite's before); "
            f"+ {t_cal / n_aug * 1e3:.1f} ms of calibration in the scene preparation; augment_frame without "
            f"shading (scene, placement, render, composite) {t_off / n_aug * 1e3:.1f} ms"
        )
    out = REPO / "docs" / "realism_shadow.png"
    if rows:
        _grid(rows, out)
        print(f"wrote {out} ({len(rows)} rows: source | before | after, then a real car of the frame)")


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"({time.perf_counter() - t0:.0f} s)")
