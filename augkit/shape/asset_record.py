"""A car asset's manifest record (:class:`AssetRecord`) and the four car classes.

The record type is shared by the manifest readers and importers (:mod:`augkit.shape.assets`)
and the parametric family (:mod:`augkit.shape.parametric`), which :mod:`augkit.shape.assets`
also draws from; it lives here, below both, so that neither imports the other to get it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from augkit.errors import ShapeSpaceError

__all__ = ["CAR_CLASSES", "AssetRecord", "parse_frame"]

#: The four classes of the paper, in this order everywhere.
CAR_CLASSES = ("small_car", "car", "large_car", "suv")

_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
_AXES = {"x": 0, "y": 1, "z": 2}
_SIGNED_AXIS = re.compile(r"^([+-]?)([xyz])$")


@dataclass(frozen=True)
class AssetRecord:
    """One car asset of a manifest."""

    name: str
    """Unique identifier (letters, digits, ``_ - .``)."""
    source: str
    """Where it comes from (repository and path, or the generator)."""
    licence: str
    """Licence of the asset as its source states it."""
    car_class: str
    """One of :data:`CAR_CLASSES`."""
    dims_lhw: tuple[float, float, float]
    """KITTI box of the car (length, height, width of the body *without* mirrors), metres;
    see :func:`body_box`."""
    path: str
    """Mesh file relative to the repository root (or absolute), or ``parametric:<class>/<i>?seed=<s>``."""
    notes: str = ""
    """Free text."""
    units: str = "m"
    """Native length unit of the file: ``m``, ``cm``, ``mm`` or ``in``."""
    up_axis: str = "-y"
    """Native up axis, signed (``+z``, ``-y`` ...)."""
    length_axis: str = "x"
    """Native axis along the car's length (``x``, ``y`` or ``z``)."""
    forward_sign: int = 1
    """``+1`` when the car's front is at ``+length_axis``, ``-1`` otherwise."""
    width_mirrors: float | None = None
    """Full width including the side mirrors, metres (``None``: the same as the body width)."""

    def __post_init__(self):
        if self.car_class not in CAR_CLASSES:
            raise ShapeSpaceError(
                f"asset {self.name!r}: car_class must be one of {list(CAR_CLASSES)}, got {self.car_class!r}"
            )
        dims = tuple(float(d) for d in self.dims_lhw)
        if len(dims) != 3 or not all(np.isfinite(dims)) or min(dims) <= 0:
            raise ShapeSpaceError(f"asset {self.name!r}: dims_lhw must be 3 positive metres, got {self.dims_lhw!r}")
        object.__setattr__(self, "dims_lhw", dims)
        wm = dims[2] if self.width_mirrors is None else float(self.width_mirrors)
        if not (np.isfinite(wm) and wm >= dims[2] - 1e-6):
            raise ShapeSpaceError(
                f"asset {self.name!r}: width_mirrors must be >= the body width {dims[2]}, got {self.width_mirrors!r}"
            )
        object.__setattr__(self, "width_mirrors", wm)
        parse_frame(self.units, self.up_axis, self.length_axis, self.forward_sign)


def parse_frame(units, up_axis, length_axis, forward_sign):
    """Validate a source-frame description; returns (scale, up vector, forward vector)."""
    if units not in _UNITS:
        raise ShapeSpaceError(f"units must be one of {sorted(_UNITS)}, got {units!r}")
    m = _SIGNED_AXIS.match(str(up_axis))
    if not m:
        raise ShapeSpaceError(f"up_axis must be a signed axis like '+z' or '-y', got {up_axis!r}")
    up = np.zeros(3)
    up[_AXES[m.group(2)]] = -1.0 if m.group(1) == "-" else 1.0
    if length_axis not in _AXES:
        raise ShapeSpaceError(f"length_axis must be 'x', 'y' or 'z', got {length_axis!r}")
    if length_axis == m.group(2):
        raise ShapeSpaceError(f"length_axis {length_axis!r} cannot be the up axis {up_axis!r}")
    if forward_sign not in (1, -1):
        raise ShapeSpaceError(f"forward_sign must be +1 or -1, got {forward_sign!r}")
    fwd = np.zeros(3)
    fwd[_AXES[length_axis]] = float(forward_sign)
    return _UNITS[units], up, fwd
