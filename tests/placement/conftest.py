import numpy as np

from tests.render.conftest import renderer  # noqa: F401  (the process-wide offscreen renderer)


def empty_scene_checks(frame, cfg) -> dict:
    """``check_placement``'s keyword arguments for ``frame`` with nothing in the way: no labelled
    object, no car placed yet, no scan and no occluder map (each test adds the one check it tests)."""
    return dict(
        labelled_boxes=np.zeros((0, 7)),
        labelled_box2d=np.zeros((0, 4)),
        placed=[],
        points_rect=None,
        occluders=None,
        P2=frame.calib.P2,
        image_size=frame.image_size,
        cfg=cfg,
    )
