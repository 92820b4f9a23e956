"""Pictures of an augmented set: before / after per frame, orientation and depth histograms."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from augkit.formats.manifest import read_frame_record, record_path
from augkit.geometry import box_to_corners
from augkit.geometry.conventions import BOX_EDGES
from augkit.io import atomic_path
from augkit.kitti import read_label, write_image

_RED, _GREEN = (230, 40, 40), (40, 220, 60)


def _draw_boxes(img: np.ndarray, boxes, P2, color, thickness=2) -> None:
    import cv2

    for b in np.atleast_2d(boxes):
        c = box_to_corners(b)
        h = c @ P2[:, :3].T + P2[:, 3]
        if (h[:, 2] < 0.5).any():
            continue
        uv = h[:, :2] / h[:, 2:3]
        for e0, e1 in BOX_EDGES:
            cv2.line(
                img,
                tuple(np.round(uv[e0]).astype(int)),
                tuple(np.round(uv[e1]).astype(int)),
                color,
                thickness,
                cv2.LINE_AA,
            )
        # front face crossed, as `augkit inspect` draws it
        for e0, e1 in ((0, 5), (1, 4)):
            cv2.line(
                img, tuple(np.round(uv[e0]).astype(int)), tuple(np.round(uv[e1]).astype(int)), color, 1, cv2.LINE_AA
            )


def before_after_image(frame, res) -> np.ndarray:
    """(2H + 4, W, 3) uint8: the input with its labelled 3D boxes (red) above the output with
    the new cars' boxes (green)."""
    before = frame.image.copy()
    real = frame.labels.type != "DontCare"
    _draw_boxes(before, frame.labels.boxes[real], frame.calib.P2, _RED)
    after = res.image.copy()
    _draw_boxes(after, frame.labels.boxes[real], frame.calib.P2, _RED, 1)
    if res.placements:
        _draw_boxes(after, np.stack([p.box for p in res.placements]), frame.calib.P2, _GREEN)
    gap = np.full((4, before.shape[1], 3), 255, np.uint8)
    return np.concatenate([before, gap, after], 0)


def draw_before_after(frame, res, path) -> None:
    """Write :func:`before_after_image` as a PNG, atomically."""
    write_image(path, before_after_image(frame, res))


def draw_histograms(out: Path, frames: list[str], path) -> None:
    """Orientation (alpha) and depth histograms of the Car labels before (input) and after
    (input + new cars) augmentation, from the run's records and the input labels it kept."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    before_a, before_z, new_a, new_z = [], [], [], []
    for f in frames:
        rec = read_frame_record(record_path(out, f))
        lab = read_label(Path(out) / "training" / "label_2" / f"{f}.txt")
        n_new = len(rec.cars)
        n_in = len(lab) - n_new
        cars = np.nonzero(lab.type[:n_in] == "Car")[0]
        before_a += lab.alpha[cars].tolist()
        before_z += lab.location[cars, 2].tolist()
        new_a += lab.alpha[n_in:].tolist()
        new_z += lab.location[n_in:, 2].tolist()
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2), dpi=80)
    for a, (b, nw, bins, name) in zip(
        ax,
        (
            (before_a, new_a, np.linspace(-np.pi, np.pi, 13), "alpha (rad)"),
            (before_z, new_z, np.linspace(0, 60, 13), "depth z (m)"),
        ),
    ):
        a.hist([b, nw], bins=bins, stacked=True, color=["#d33", "#3b3"], label=["input cars", "new cars"])
        a.set_xlabel(name)
        a.set_ylabel("cars")
    ax[0].legend(fontsize=8)
    fig.suptitle(
        f"{len(frames)} frames: {len(before_a)} input cars, {len(new_a)} new cars (stacked = after)", fontsize=10
    )
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
