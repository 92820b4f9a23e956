"""Placement of synthetic cars (numpy only): the road plane from LIDAR, rays, the kept
allocentric viewpoint with a bounded perturbation, and the rejection tests."""

from augkit.placement.ground import GroundConfig, GroundPlane, GroundPlaneError, fit_ground_plane
from augkit.placement.heading import DatasetVehicles, HeadingPrior, frame_heading_prior
from augkit.placement.prior import PositionPrior, draw_placement
from augkit.placement.sampling import (
    MeshChoice,
    Placement,
    PlacementConfig,
    check_placement,
    make_placement,
    sample_placement,
    sort_points,
)
from augkit.placement.support import SupportConfig, SupportMap

__all__ = [n for n in dir() if not n.startswith("_")]
