"""The train / val split of an experiment: the bundled Chen et al. lists or two split files,
checked against the KITTI root before any work.

``chen`` is the split of Chen et al. (3DOP, NIPS 2015; Mono3D and ROI-10D's validation): 3712
train and 3769 val frame ids of KITTI's object ``training`` frames, bundled as
``data/kitti_splits/{train,val}.txt`` (provenance in ``data/kitti_splits/PROVENANCE.md``).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from augkit.experiment.errors import ExperimentError
from augkit.kitti import read_split
from augkit.resources import data_dir

__all__ = ["Split", "bundled_split_dir", "check_frames_present", "resolve_split", "velodyne_note"]

#: Files every split frame needs in ROOT (train: the labels to learn from; val: the ground truth).
NEEDED = (("image_2", "png"), ("calib", "txt"), ("label_2", "txt"))


@dataclass(frozen=True)
class Split:
    """``name`` (``chen`` or ``files``), the frame ids in file order, and the files they came from."""

    name: str
    train: tuple[str, ...]
    val: tuple[str, ...]
    train_file: Path
    val_file: Path

    def digest(self) -> dict:
        """sha256 (16 hex) of each id list, as written one id per line: what a resume compares."""
        h = lambda ids: hashlib.sha256("".join(f"{i}\n" for i in ids).encode()).hexdigest()[:16]
        return {
            "name": self.name,
            "n_train": len(self.train),
            "n_val": len(self.val),
            "train_sha256": h(self.train),
            "val_sha256": h(self.val),
        }


def bundled_split_dir() -> Path:
    """Folder of the bundled split lists (``<data>/kitti_splits``)."""
    return data_dir() / "kitti_splits"


def resolve_split(spec: str) -> Split:
    """``chen`` (the bundled lists) or ``FILE_TRAIN,FILE_VAL``; ids read by :func:`augkit.kitti.read_split`
    (a bad line is an error naming file and line). Train and val must not share a frame."""
    spec = spec.strip()
    if spec == "chen":
        d = bundled_split_dir()
        train_file, val_file, name = d / "train.txt", d / "val.txt", "chen"
    else:
        parts = [p.strip() for p in spec.split(",")]
        if len(parts) != 2 or not all(parts):
            raise ExperimentError(f"--split: expected 'chen' or FILE_TRAIN,FILE_VAL, got {spec!r}")
        train_file, val_file, name = Path(parts[0]), Path(parts[1]), "files"
    for f in (train_file, val_file):
        if not f.is_file():
            raise ExperimentError(f"{f}: split file not found")
    train, val = read_split(train_file), read_split(val_file)
    for f, ids in ((train_file, train), (val_file, val)):
        if not ids:
            raise ExperimentError(f"{f}: split file lists no frame")
    both = sorted(set(train) & set(val))
    if both:
        raise ExperimentError(
            f"{train_file} and {val_file} share {len(both)} frame(s) ({', '.join(both[:5])}"
            f"{', ...' if len(both) > 5 else ''}): train and val must not overlap"
        )
    return Split(name, tuple(train), tuple(val), train_file, val_file)


def check_frames_present(kitti_dir: Path, split: Split) -> None:
    """One error for every split frame that ROOT lacks (image_2, calib or label_2): how many, the first few."""
    missing = []
    for part, ids in (("train", split.train), ("val", split.val)):
        have = {sub: {p.stem for p in (kitti_dir / sub).glob(f"*.{ext}")} for sub, ext in NEEDED}
        missing += [(part, i) for i in ids if not all(i in have[sub] for sub, _ in NEEDED)]
    if missing:
        n = len(split.train) + len(split.val)
        by = {p: sum(1 for q, _ in missing if q == p) for p in ("train", "val")}
        raise ExperimentError(
            f"{kitti_dir}: {len(missing)} of the split's {n} frames are missing ({by['train']} train, {by['val']} val; "
            f"each needs image_2/, calib/ and label_2/ files), first: {', '.join(i for _, i in missing[:5])}; "
            f"pass --split FILE_TRAIN,FILE_VAL listing the frames this root has"
        )


def velodyne_note(kitti_dir: Path, train_ids) -> str | None:
    """The line saying which stages skip the train frames without a velodyne scan, or None when all have one."""
    have = {p.stem for p in (kitti_dir / "velodyne").glob("*.bin")}
    lack = [i for i in train_ids if i not in have]
    if not lack:
        return None
    head = ", ".join(lack[:5]) + (", ..." if len(lack) > 5 else "")
    return (
        f"{len(lack)} of {len(train_ids)} train frames have no velodyne scan ({head}): annotate-shapes records the "
        f"mean shape for their cars (no LIDAR points to fit), extract-meshes takes no mesh from them, render "
        f"leaves them unchanged (no ground plane to place cars on), train has no depth-map supervision on them"
    )
