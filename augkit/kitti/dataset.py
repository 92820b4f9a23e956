"""A KITTI object dataset on disk and its frames.

A root may be the folder holding ``training/`` or ``training/`` itself; frames live in
``image_2/``, ``velodyne/``, ``calib/``, ``label_2/`` as ``NNNNNN.{png,bin,txt,txt}``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from augkit.errors import KittiFormatError
from augkit.kitti.calib import Calib, read_calib
from augkit.kitti.images import read_image
from augkit.kitti.labels import Labels, read_label
from augkit.kitti.velodyne import read_velodyne

_SUBDIRS = ("image_2", "calib", "label_2")


def resolve_root(root: str | os.PathLike, split: str = "training") -> Path:
    """The folder holding ``image_2/``, ``calib/``, ``label_2/`` (``root/training`` or ``root``)."""
    root = Path(root)
    if not root.is_dir():
        raise KittiFormatError(root, "dataset root is not a directory")
    for cand in (root / split, root):
        if all((cand / s).is_dir() for s in _SUBDIRS):
            return cand
    raise KittiFormatError(
        root, f"not a KITTI object root: expected {split}/ or {', '.join(s + '/' for s in _SUBDIRS)} in it"
    )


def list_frames(root: str | os.PathLike) -> list[str]:
    """Sorted ids of the frames that have an image, a calib and a label file."""
    r = resolve_root(root)
    ids = {p.stem for p in (r / "image_2").glob("*.png")}
    ids &= {p.stem for p in (r / "calib").glob("*.txt")}
    ids &= {p.stem for p in (r / "label_2").glob("*.txt")}
    return sorted(ids)


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame: RGB image (H, W, 3) uint8, calibration, labels, and the scan if present."""

    frame_id: str
    image: np.ndarray
    calib: Calib
    labels: Labels
    points_velo: np.ndarray | None
    root: Path

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.image.shape[1], self.image.shape[0]

    def path(self, sub: str) -> Path:
        ext = {"image_2": "png", "velodyne": "bin"}.get(sub, "txt")
        return self.root / sub / f"{self.frame_id}.{ext}"


def check_frame_consistency(image_size, calib: Calib, labels: Labels, image_path) -> None:
    """Raise KittiFormatError if the image size disagrees with the calib and the labels.

    KITTI images range from 1224 x 370 to 1242 x 376; the principal point of ``P2`` lies near
    the image centre, and every labelled 2D box lies inside the image (KITTI clips boxes to
    ``[0, W-1] x [0, H-1]``; one pixel of slack).
    """
    W, H = image_size
    cx, cy = calib.P2[0, 2], calib.P2[1, 2]
    if not (0.35 * W <= cx <= 0.65 * W and 0.3 * H <= cy <= 0.7 * H):
        raise KittiFormatError(
            image_path,
            f"image is {W}x{H} but calib {calib.source} has principal point ({cx:.1f}, {cy:.1f}): wrong image for "
            "this frame?",
        )
    if len(labels):
        b = labels.bbox
        worst = int(np.argmax(np.maximum(b[:, 2] - W, b[:, 3] - H)))
        if b[worst, 2] > W or b[worst, 3] > H or b[:, :2].min() < -1:
            raise KittiFormatError(
                image_path,
                f"image is {W}x{H} but {labels.source}:{worst + 1} has a 2D box reaching "
                f"({b[worst, 2]:.2f}, {b[worst, 3]:.2f}): wrong image for this frame?",
            )


def load_frame(root: str | os.PathLike, frame_id: str | int, *, velodyne: bool | None = None) -> Frame:
    """Load and cross-check one frame.

    Parameters
    ----------
    velodyne : True requires the scan, False skips it, None loads it when present.
    """
    r = resolve_root(root)
    fid = f"{int(frame_id):06d}" if str(frame_id).isdigit() else str(frame_id)
    image_path = r / "image_2" / f"{fid}.png"
    calib = read_calib(r / "calib" / f"{fid}.txt")
    labels = read_label(r / "label_2" / f"{fid}.txt", with_score=False)
    image = read_image(image_path)
    check_frame_consistency((image.shape[1], image.shape[0]), calib, labels, image_path)
    vpath = r / "velodyne" / f"{fid}.bin"
    points = None
    if velodyne or (velodyne is None and vpath.exists()):
        points = read_velodyne(vpath)
    return Frame(fid, image, calib, labels, points, r)
