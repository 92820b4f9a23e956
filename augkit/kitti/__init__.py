"""KITTI object-benchmark I/O (numpy + OpenCV; no torch, no OpenGL). Parsers are strict:
every error is a :class:`augkit.errors.KittiFormatError` naming ``path:line``."""

from augkit.kitti.calib import CALIB_KEYS, Calib, format_calib, parse_calib, read_calib, write_calib
from augkit.kitti.dataset import Frame, check_frame_consistency, list_frames, load_frame, resolve_root
from augkit.kitti.images import read_depth, read_image, write_depth, write_image
from augkit.kitti.labels import KITTI_TYPES, Labels, format_labels, parse_labels, read_label, write_label
from augkit.kitti.masks import read_mask, write_mask
from augkit.kitti.splits import parse_frame_ids, read_split, write_split
from augkit.kitti.velodyne import read_velodyne, write_velodyne

__all__ = [n for n in dir() if not n.startswith("_")]
