"""Training and test samples: KITTI-layout roots (+ ``depth_2``), flips, scale jitter, batches.

A sample is built in numpy from one frame of one root:

1. read the image, ``calib``, ``label_2`` (cross-checked by :func:`augkit.kitti.load_frame`)
   and the depth supervision (``depth_2/NNNNNN.png`` when present, else the LIDAR completed by
   :func:`augkit.depth.complete_depth`, or a folder of precomputed maps);
2. optionally flip horizontally (:func:`flip_frame`: the image, the depth, ``P2`` and every
   3D label mirrored exactly);
3. resize so that the shorter side is ``short_side x jitter`` (``P2`` and 2D boxes follow;
   3D labels are unchanged, the camera changed);
4. pad right / bottom to a multiple of 32.

The lifting targets (:func:`augkit.train.lifting.box_to_allo_targets`) are computed from the
augmented labels and ``P2``, so the allocentric quaternion of a flipped car is the mirrored
one. Randomness comes from a ``np.random.Generator`` given by the caller.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from augkit import formats
from augkit.depth import complete_depth
from augkit.errors import KittiFormatError
from augkit.geometry import split_P, wrap_angle, yaw_ego_to_allo
from augkit.kitti import (
    Calib,
    Labels,
    check_frame_consistency,
    read_calib,
    read_depth,
    read_image,
    read_label,
    read_velodyne,
)
from augkit.train.lifting import box_to_allo_targets

PAD = 32


@dataclass(frozen=True)
class FrameRef:
    """One frame of one dataset root (``root`` holds ``image_2/`` etc.)."""

    root: Path
    frame_id: str


def resolve_image_root(root: str | os.PathLike, *, need_labels: bool) -> Path:
    """The folder holding ``image_2/`` and ``calib/`` (and ``label_2/`` when ``need_labels``)."""
    root = Path(root)
    if not root.is_dir():
        raise KittiFormatError(root, "dataset root is not a directory")
    subs = ("image_2", "calib") + (("label_2",) if need_labels else ())
    for cand in (root / "training", root):
        if all((cand / s).is_dir() for s in subs):
            return cand
    for cand in (root / "training", root):
        if (cand / "image_2").is_dir():
            missing = [s for s in subs if not (cand / s).is_dir()]
            raise KittiFormatError(
                cand,
                f"no {', '.join(s + '/' for s in missing)} folder: a training root needs image_2/, calib/, label_2/",
            )
    raise KittiFormatError(root, f"not a KITTI root: expected training/ or {', '.join(s + '/' for s in subs)} in it")


def list_frame_refs(roots, *, need_labels: bool = True, frames=None) -> list[FrameRef]:
    """Frames of the roots, in root order then id order (ids with an image and a calib, + a label)."""
    refs = []
    for root in roots:
        r = resolve_image_root(root, need_labels=need_labels)
        ids = {p.stem for p in (r / "image_2").glob("*.png")} & {p.stem for p in (r / "calib").glob("*.txt")}
        if need_labels:
            ids &= {p.stem for p in (r / "label_2").glob("*.txt")}
        if frames is not None:
            want = [f"{int(f):06d}" if str(f).isdigit() else str(f) for f in frames]
            missing = [f for f in want if f not in ids]
            if missing:
                raise KittiFormatError(
                    r, f"frame(s) {', '.join(missing[:5])} not found (need image_2/ and calib/ files)"
                )
            ids = want
        if not ids:
            raise KittiFormatError(
                r,
                "no frames (image_2/NNNNNN.png with calib/NNNNNN.txt"
                + (" and label_2/NNNNNN.txt)" if need_labels else ")"),
            )
        refs += [FrameRef(r, f) for f in sorted(ids)]
    return refs


def _png_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG header, None when the file is not a PNG."""
    import struct

    with open(path, "rb") as fh:
        head = fh.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def check_frames(refs: list[FrameRef], *, need_labels: bool) -> list[Labels]:
    """Validate every frame before any work (calib, labels, image size vs. calib and boxes).

    Reads only the PNG headers, so a large set is checked in seconds; raises the
    :class:`KittiFormatError` of the first bad frame. Returns the labels read, one per ref
    (empty for a frame without a label file).
    """
    empty = Labels.empty(with_score=False)
    out = []
    for ref in refs:
        calib = read_calib(ref.root / "calib" / f"{ref.frame_id}.txt")
        lp = ref.root / "label_2" / f"{ref.frame_id}.txt"
        labels = read_label(lp, with_score=False) if (need_labels or lp.is_file()) else empty
        ip = ref.root / "image_2" / f"{ref.frame_id}.png"
        size = _png_size(ip)
        if size is None:
            img = read_image(ip)  # raises the decode error
            size = (img.shape[1], img.shape[0])
        check_frame_consistency(size, calib, labels, ip)
        out.append(labels)
    return out


def read_shapes(path: str | os.PathLike, spaces: dict | None = None) -> dict[tuple[str, int], np.ndarray]:
    """SHAPES.jsonl -> {(frame, label_index): unit latent (d,) float32} (other keys ignored).

    Lines are read by the contract's reader (:func:`augkit.formats.shapes.read_shapes`: one
    :class:`~augkit.formats.shapes.ShapesFormatError` naming ``path:line`` for a bad record).
    ``spaces``: a dict that gets ``space_sha256 -> "path:line"`` of the first record of each
    shape space met (latents of different spaces are different coordinates: the caller refuses
    a mix, :func:`check_one_space`).
    """
    out = {}
    for rec in formats.shapes.read_shapes(path):
        if spaces is not None:
            spaces.setdefault(rec.space_sha256, rec.where)
        lat = rec.latent.astype(np.float32)
        out[rec.key] = lat / np.linalg.norm(lat)
    return out


def check_one_space(spaces: dict) -> None:
    """Raise TrainingDataError when the shape latents come from more than one shape space."""
    if len(spaces) > 1:
        from augkit.errors import TrainingDataError

        (a, pa), (b, pb) = list(spaces.items())[:2]
        raise TrainingDataError(
            f"shape latents from different shape spaces: {pa} has space_sha256 {a}, {pb} has {b}; "
            f"annotate every root with the same --shape-space"
        )


def read_render_shapes(root: str | os.PathLike, spaces: dict | None = None) -> dict[tuple[str, int], np.ndarray]:
    """Latents of the cars a render stage inserted: ``ROOT/manifest.jsonl`` (per frame, per car
    ``label_index`` and ``mesh``) joined with ``ROOT/MESHLIB/index.jsonl`` (``file`` -> ``latent``),
    both read by their contract's reader (:mod:`augkit.formats.manifest`,
    :mod:`augkit.formats.meshlib`: errors name ``path:line``).

    ``ROOT`` is an ``augkit build-dataset`` output; returns {} when either file is absent.
    ``spaces`` as in :func:`read_shapes` (from the index's ``space_sha256``).
    """
    root = Path(root)
    man, idx = root / formats.manifest.MANIFEST, root / "MESHLIB" / formats.meshlib.INDEX
    if not (man.is_file() and idx.is_file()):
        return {}
    lat = {}
    for rec in formats.meshlib.read_index(idx):
        if rec.latent is None:
            raise formats.MeshlibFormatError(
                idx, "missing latent (the trainer reads the inserted cars' shapes)", rec.line
            )
        lat[rec.file] = rec.latent.astype(np.float32)
        if spaces is not None and rec.space_sha256 is not None:
            spaces.setdefault(rec.space_sha256, rec.where)
    out = {}
    for rec in formats.manifest.read_manifest(man):
        for car in rec.cars:
            v = lat.get(car["mesh"])
            if v is not None and np.linalg.norm(v) > 0:
                out[(rec.frame, car["label_index"])] = v / np.linalg.norm(v)
    return out


def flip_calib_P2(P2: np.ndarray, width: int) -> np.ndarray:
    """``P2`` of the horizontally flipped image (``u' = W - 1 - u``), same frame.

    With ``P2 = K [I | t]``, mirroring the camera-2 frame (``X' + t_x = -(X + t_x)``) and
    ``c_x' = W - 1 - c_x`` project every mirrored point to the flipped pixel.
    """
    K, t = split_P(P2)
    K = K.copy()
    K[0, 2] = width - 1 - K[0, 2]
    return np.concatenate([K, (K @ t)[:, None]], 1)


def mirror_points(points_rect: np.ndarray, P2: np.ndarray) -> np.ndarray:
    """(N, 3) points mirrored with the image flip: ``x' = -x - 2 t_x`` (``t = K^-1 P2[:, 3]``)."""
    t = split_P(P2)[1]
    out = np.array(points_rect, dtype=np.float64, copy=True)
    out[:, 0] = -out[:, 0] - 2 * t[0]
    return out


def flip_labels(labels: Labels, P2: np.ndarray, width: int) -> Labels:
    """Labels of the horizontally flipped image (3D boxes mirrored as :func:`mirror_points`).

    ``x' = -x - 2 t_x``; ``rotation_y' = pi - rotation_y`` (the heading's x flips);
    ``alpha' = rotation_y' - atan2(x', z)`` (``augkit.geometry.yaw_ego_to_allo``);
    2D boxes ``x1' = W - 1 - x2``, ``x2' = W - 1 - x1``. DontCare rows keep their
    placeholder 3D values.
    """
    loc = mirror_points(labels.location, P2) if len(labels) else labels.location.copy()
    ry = wrap_angle(np.pi - labels.rotation_y)
    alpha = yaw_ego_to_allo(ry, loc[:, 0], loc[:, 2])
    dc = labels.type == "DontCare"
    loc[dc] = labels.location[dc]
    ry = np.where(dc, labels.rotation_y, ry)
    alpha = np.where(dc, labels.alpha, alpha)
    b = labels.bbox
    bbox = np.stack([width - 1 - b[:, 2], b[:, 1], width - 1 - b[:, 0], b[:, 3]], 1)
    return Labels(
        labels.type,
        labels.truncated,
        labels.occluded,
        alpha,
        bbox,
        labels.dims_hwl,
        loc,
        ry,
        labels.score,
        labels.source,
    )


def scale_P2(P2: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """``P2`` after resizing the image by (sx, sy) with pixel centres at integers (``u' = (u + .5) s - .5``)."""
    P = P2.copy()
    P[0] = sx * P2[0] + (0.5 * sx - 0.5) * P2[2]
    P[1] = sy * P2[1] + (0.5 * sy - 0.5) * P2[2]
    return P


@dataclass
class Sample:
    """One augmented frame. ``image`` (H, W, 3) uint8 padded; ``size`` (w, h) before padding;
    ``P2`` (3, 4) of the resized image; ``scale`` (sx, sy) from the original image; ``flipped``;
    ``boxes2d`` (N, 4) cars in resized pixels; ``ignore2d`` (M, 4) DontCare / other vehicle
    regions; ``targets`` dict of (N, ...) lifting targets (:func:`box_to_allo_targets`) +
    ``shape`` (N, d) and ``has_shape`` (N,); ``depth`` (H, W) float32 metres, 0 = unknown."""

    ref: FrameRef
    image: np.ndarray
    size: tuple[int, int]
    P2: np.ndarray
    scale: tuple[float, float]
    flipped: bool
    boxes2d: np.ndarray
    ignore2d: np.ndarray
    targets: dict
    depth: np.ndarray | None
    original_size: tuple[int, int]


def read_depth_target(
    ref: FrameRef, calib: Calib, image_size, points_velo, source: str, folder: str
) -> np.ndarray | None:
    """Depth supervision of a frame ((H, W) float32 metres, 0 = unknown), or None."""
    W, H = image_size
    path = None
    if source in ("auto", "depth_2"):
        cand = ref.root / "depth_2" / f"{ref.frame_id}.png"
        if cand.is_file():
            path = cand
        elif source == "depth_2":
            raise KittiFormatError(cand, "depth_source is depth_2 but the frame has no depth map")
    elif source == "folder":
        path = Path(folder) / f"{ref.frame_id}.png"
    if path is not None:
        d = read_depth(path)
        if d.shape != (H, W):
            raise KittiFormatError(path, f"depth map is {d.shape[1]}x{d.shape[0]} but the image is {W}x{H}")
        return d
    if points_velo is None:
        return None

    return complete_depth(calib.velo_to_rect(points_velo), calib.P2, image_size)


def _read_frame(ref: FrameRef, cfg, *, train: bool, need_labels: bool):
    """(image, calib, labels or None, depth or None) of a frame, cross-checked."""
    calib = read_calib(ref.root / "calib" / f"{ref.frame_id}.txt")
    image_path = ref.root / "image_2" / f"{ref.frame_id}.png"
    image = read_image(image_path)
    H0, W0 = image.shape[:2]
    lp = ref.root / "label_2" / f"{ref.frame_id}.txt"
    labels = read_label(lp, with_score=False) if (need_labels or lp.is_file()) else None
    check_frame_consistency(
        (W0, H0), calib, labels if labels is not None else Labels.empty(with_score=False), image_path
    )
    depth = None
    if train:
        vpath = ref.root / "velodyne" / f"{ref.frame_id}.bin"
        need_velo = not (ref.root / "depth_2" / f"{ref.frame_id}.png").is_file() and cfg.depth_source in (
            "auto",
            "lidar",
        )
        points = read_velodyne(vpath) if need_velo and vpath.is_file() else None
        depth = read_depth_target(ref, calib, (W0, H0), points, cfg.depth_source, cfg.depth_folder)
    return image, calib, labels, depth


def load_sample(
    ref: FrameRef,
    cfg,
    rng: np.random.Generator | None,
    *,
    train: bool,
    shapes: dict | None = None,
    need_labels: bool = True,
    cache: dict | None = None,
) -> Sample:
    """Load, augment (when ``rng`` is given), resize and pad one frame; see the module docstring.

    ``cache`` (a dict the caller owns) keeps the decoded frames (image, labels, completed
    depth) between calls; the augmentation is redone every time.
    """
    import cv2

    key = (str(ref.root), ref.frame_id, train, need_labels)
    if cache is not None and key in cache:
        image, calib, labels, depth = cache[key]
    else:
        image, calib, labels, depth = _read_frame(ref, cfg, train=train, need_labels=need_labels)
        if cache is not None:
            cache[key] = (image, calib, labels, depth)
    H0, W0 = image.shape[:2]
    P2 = calib.P2.copy()
    flipped = bool(train and rng is not None and rng.random() < cfg.flip_prob)
    if flipped:
        image = np.ascontiguousarray(image[:, ::-1])
        depth = None if depth is None else np.ascontiguousarray(depth[:, ::-1])
        labels = flip_labels(labels, P2, W0)
        P2 = flip_calib_P2(P2, W0)
    short = cfg.train_short_side if train else cfg.test_short_side
    jitter = rng.uniform(*cfg.scale_jitter) if (train and rng is not None) else 1.0
    s = short * jitter / min(H0, W0)
    W1, H1 = max(1, int(round(W0 * s))), max(1, int(round(H0 * s)))
    sx, sy = W1 / W0, H1 / H0
    image = cv2.resize(image, (W1, H1), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    if depth is not None:
        depth = cv2.resize(depth, (W1, H1), interpolation=cv2.INTER_NEAREST)
    P2 = scale_P2(P2, sx, sy)
    Hp, Wp = -(-H1 // PAD) * PAD, -(-W1 // PAD) * PAD
    img = np.zeros((Hp, Wp, 3), np.uint8)
    img[:H1, :W1] = image
    if depth is not None:
        dp = np.zeros((Hp, Wp), np.float32)
        dp[:H1, :W1] = depth
        depth = dp
    boxes2d = np.zeros((0, 4))
    ignore2d = np.zeros((0, 4))
    targets = {}
    if labels is not None:
        to_px = lambda b: np.stack(
            [
                (b[:, 0] + 0.5) * sx - 0.5,
                (b[:, 1] + 0.5) * sy - 0.5,
                (b[:, 2] + 0.5) * sx - 0.5,
                (b[:, 3] + 0.5) * sy - 0.5,
            ],
            1,
        )
        is_cls = np.isin(labels.type, cfg.classes)
        b = to_px(labels.bbox)
        tall = (b[:, 3] - b[:, 1]) >= cfg.min_box_height
        keep = is_cls & tall
        boxes2d = b[keep]
        # DontCare, the confusable vehicle classes and too-small cars: neither positive nor negative.
        ign = (labels.type == "DontCare") | np.isin(labels.type, ("Van", "Truck", "Tram", "Misc")) | (is_cls & ~tall)
        ignore2d = b[ign]
        idx = np.nonzero(keep)[0]
        targets = {k: v.astype(np.float32) for k, v in box_to_allo_targets(labels.boxes[keep], P2).items()}
        d = cfg.shape_dim
        shp = np.zeros((len(idx), d), np.float32)
        has = np.zeros(len(idx), bool)
        for j, li in enumerate(idx):
            lat = (shapes or {}).get((ref.frame_id, int(li)))
            if lat is not None and lat.shape == (d,):
                shp[j] = lat
                has[j] = True
        targets["shape"] = shp
        targets["has_shape"] = has
        targets["label_index"] = idx
    return Sample(ref, img, (W1, H1), P2, (sx, sy), flipped, boxes2d, ignore2d, targets, depth, (W0, H0))


def collate(samples: list[Sample]):
    """Batch tensors: images (B, 3, H, W) in [0, 1] (zero padding to the largest), P2 (B, 3, 4), depth (B, 1, H, W)
    or None."""
    import torch

    H = max(s.image.shape[0] for s in samples)
    W = max(s.image.shape[1] for s in samples)
    img = np.zeros((len(samples), H, W, 3), np.uint8)
    dep = np.zeros((len(samples), 1, H, W), np.float32)
    for i, s in enumerate(samples):
        img[i, : s.image.shape[0], : s.image.shape[1]] = s.image
        if s.depth is not None:
            dep[i, 0, : s.depth.shape[0], : s.depth.shape[1]] = s.depth
    images = torch.from_numpy(img).permute(0, 3, 1, 2).float().div_(255.0)
    P2 = torch.from_numpy(np.stack([s.P2 for s in samples])).float()
    return images, P2, torch.from_numpy(dep)
