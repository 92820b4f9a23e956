"""Inference: 2D detection, 2D NMS (0.65), lifting, bird's-eye-view NMS (0.05), KITTI files.

The model sees the image alone. ``oracle_lidar_depth`` is an *ablation* that replaces the
depth stream's map by the frame's completed LIDAR where it has a value; it is never the default.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from augkit.depth import complete_depth
from augkit.errors import KittiFormatError
from augkit.geometry import bev_iou, wrap_angle, yaw_ego_to_allo
from augkit.io import atomic_write_text
from augkit.kitti import Labels, format_labels, read_calib, read_velodyne
from augkit.train.trainer import config_from_dict, load_checkpoint


@dataclass(frozen=True)
class PredictSummary:
    frames: int
    detections: int
    seconds: float
    out_dir: Path


def bev_nms(boxes7: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy NMS on rotated bird's-eye-view IoU (``augkit.geometry.bev_iou``); kept indices by score."""
    order = np.argsort(-scores, kind="stable")
    if len(order) == 0:
        return order
    iou = bev_iou(boxes7[order], boxes7[order])
    keep, dead = [], np.zeros(len(order), bool)
    for i in range(len(order)):
        if dead[i]:
            continue
        keep.append(order[i])
        dead |= iou[i] > iou_threshold
    return np.array(keep, dtype=np.int64)


def detect(model, sample, *, oracle_depth: np.ndarray | None = None, device: str = "cpu"):
    """Detections of one test sample in its *original* image.

    Returns
    -------
    dict with ``bbox`` (N, 4) original pixels, ``boxes`` (N, 7) KITTI boxes (camera frame),
    ``score`` (N,), ``score2d`` (N,), ``conf3d`` (N,); sorted by score.
    """
    import torch

    from augkit.train.data import collate
    from augkit.train.detection import decode, nms
    from augkit.train.lifting import corners_to_kitti_box
    from augkit.train.losses import anchors_for, lift_rois

    if sample.flipped:
        raise ValueError("detect expects an unflipped test sample")
    cfg = model.cfg
    images, P2, _ = (t.to(device) for t in collate([sample]))
    with torch.no_grad():
        override = None
        if oracle_depth is not None:
            override = torch.as_tensor(oracle_depth, dtype=torch.float32, device=device)
        out = model(images, P2, log_depth_override=override)
        anchors = anchors_for(model, out)
        scores = torch.sigmoid(out["logits"][0, :, 0])
        keep = scores > cfg.score_threshold
        sc, an, de = scores[keep], anchors[keep], out["deltas"][0][keep]
        if len(sc) > 1000:
            top = sc.topk(1000).indices
            sc, an, de = sc[top], an[top], de[top]
        boxes = decode(an, de)
        W1, H1 = sample.size
        boxes[:, 0::2] = boxes[:, 0::2].clamp(0, W1 - 1)
        boxes[:, 1::2] = boxes[:, 1::2].clamp(0, H1 - 1)
        ok = (boxes[:, 2] - boxes[:, 0] > 1) & (boxes[:, 3] - boxes[:, 1] > 1)
        boxes, sc = boxes[ok], sc[ok]
        k = nms(boxes, sc, cfg.nms_2d)[: cfg.max_detections]
        boxes, sc = boxes[k], sc[k]
        empty = {
            "bbox": np.zeros((0, 4)),
            "boxes": np.zeros((0, 7)),
            "score": np.zeros(0),
            "score2d": np.zeros(0),
            "conf3d": np.zeros(0),
        }
        if len(sc) == 0:
            return empty
        rois = torch.cat([torch.zeros(len(boxes), 1, device=device), boxes], 1)
        res = model.lift(out, rois)
        corners = lift_rois(cfg, res, rois, P2.expand(len(boxes), 3, 4))["corners"]
        conf = torch.sigmoid(res["conf3d"][:, 0])
    b7 = corners_to_kitti_box(corners.double().cpu().numpy())
    s2 = sc.double().cpu().numpy()
    c3 = conf.double().cpu().numpy()
    score = s2 * c3 if cfg.score_with_3d else s2
    front = b7[:, 2] > 0.5
    b7, s2, c3, score, bx = b7[front], s2[front], c3[front], score[front], boxes.double().cpu().numpy()[front]
    keep = bev_nms(b7, score, cfg.nms_bev)
    sx, sy = sample.scale
    W0, H0 = sample.original_size
    bx = bx[keep]
    bb = np.stack(
        [
            (bx[:, 0] + 0.5) / sx - 0.5,
            (bx[:, 1] + 0.5) / sy - 0.5,
            (bx[:, 2] + 0.5) / sx - 0.5,
            (bx[:, 3] + 0.5) / sy - 0.5,
        ],
        1,
    )
    bb[:, 0::2] = bb[:, 0::2].clip(0, W0 - 1)
    bb[:, 1::2] = bb[:, 1::2].clip(0, H0 - 1)
    b7 = b7[keep]
    b7[:, 6] = wrap_angle(b7[:, 6])
    return {"bbox": bb, "boxes": b7, "score": score[keep], "score2d": s2[keep], "conf3d": c3[keep]}


def detections_to_labels(det: dict, cls: str):
    """KITTI prediction labels (16 columns) of :func:`detect`'s output."""
    n = len(det["score"])
    b = det["boxes"]
    return Labels(
        np.array([cls] * n, dtype="<U8"),
        np.zeros(n),
        np.zeros(n, dtype=np.int64),
        yaw_ego_to_allo(b[:, 6], b[:, 0], b[:, 2]) if n else np.zeros(0),
        det["bbox"],
        b[:, 3:6],
        b[:, :3],
        b[:, 6],
        det["score"],
    )


def oracle_log_depth(ref, sample) -> np.ndarray:
    """(1, 1, H/4, W/4) log-depth of the frame's completed LIDAR at the stride-4 cell centres (NaN = no value)."""
    import cv2

    vpath = ref.root / "velodyne" / f"{ref.frame_id}.bin"
    if not vpath.is_file():
        raise KittiFormatError(vpath, "--oracle-lidar-depth needs the frame's velodyne scan")
    calib = read_calib(ref.root / "calib" / f"{ref.frame_id}.txt")
    d = complete_depth(calib.velo_to_rect(read_velodyne(vpath)), calib.P2, sample.original_size)
    d = cv2.resize(d, sample.size, interpolation=cv2.INTER_NEAREST)
    Hp, Wp = sample.image.shape[:2]
    full = np.zeros((Hp, Wp), np.float32)
    full[: d.shape[0], : d.shape[1]] = d
    s = full[2::4, 2::4]
    with np.errstate(divide="ignore"):
        return np.where(s > 0.5, np.log(np.maximum(s, 1e-6)), np.nan)[None, None]


def predict(
    checkpoint,
    data_root,
    out_dir,
    *,
    frames=None,
    device: str = "cpu",
    oracle_lidar_depth: bool = False,
    progress: bool = True,
) -> PredictSummary:
    """Write ``out_dir/NNNNNN.txt`` (16 columns; empty when nothing is detected) for each frame."""
    from tqdm import tqdm

    from augkit.train.data import check_frames, list_frame_refs, load_sample
    from augkit.train.model import ROI10D

    ck = load_checkpoint(checkpoint, None, device)
    cfg = config_from_dict(ck["config"])
    if ck["signature"] != cfg.model_signature():
        raise KittiFormatError(checkpoint, "checkpoint's signature does not match its own config (edited file?)")
    model = ROI10D(cfg).to(device)
    try:
        model.load_state_dict(ck["model"])
    except RuntimeError as e:
        raise KittiFormatError(
            checkpoint, f"weights do not fit the model of its config: {str(e).splitlines()[0]}"
        ) from None
    model.eval()
    refs = list_frame_refs([data_root], need_labels=False, frames=frames)
    check_frames(refs, need_labels=False)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    n_det = 0
    for ref in tqdm(refs, disable=not progress, unit="img", desc="predict"):
        sample = load_sample(ref, cfg, None, train=False, need_labels=False)
        oracle = oracle_log_depth(ref, sample) if oracle_lidar_depth else None
        det = detect(model, sample, oracle_depth=oracle, device=device)
        labels = detections_to_labels(det, cfg.classes[0])
        n_det += len(labels)
        atomic_write_text(out / f"{ref.frame_id}.txt", format_labels(labels))
    return PredictSummary(len(refs), n_det, time.perf_counter() - t0, out)
