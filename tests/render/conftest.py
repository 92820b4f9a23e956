import numpy as np
import pytest


@pytest.fixture(scope="session")
def renderer():
    """The process-wide renderer; skips where no offscreen GL backend exists."""
    from augkit.errors import MissingDependencyError

    try:
        from augkit.render import get_renderer

        return get_renderer(1242, 375)
    except MissingDependencyError as e:
        pytest.skip(f"no offscreen GL: {e}")


def box_mesh(box, rgb=(200, 50, 50)):
    """A closed box mesh in the object frame of a KITTI label (x, y, z, h, w, l, ry), vertex-coloured."""
    import trimesh

    h, w, l = box[3:6]
    m = trimesh.creation.box(extents=(l, h, w))
    m.apply_translation((0.0, -h / 2, 0.0))
    m.visual.vertex_colors = np.tile([*rgb, 255], (len(m.vertices), 1)).astype(np.uint8)
    return m
