"""Offscreen rendering (pyrender): the ONE module tree of augkit that imports pyrender / OpenGL.

Importing this package picks the GL backend (EGL first, OSMesa as the fallback) and sets
``PYOPENGL_PLATFORM`` before anything imports OpenGL (see :mod:`augkit.render.gl`); pyrender
itself is imported when the first :class:`Renderer` is made.

>>> from augkit.render import Renderer, T_from_box
>>> r = Renderer(1242, 375)
>>> layers = r.render([(mesh, T_from_box(box))], calib.P2)   # color, depth, instance
"""

from augkit.render.gl import select_backend

# Decide the platform now, before any other module can import OpenGL on the wrong one.
try:
    select_backend()
except Exception:  # reported with its install hint when a Renderer is made
    pass

from augkit.render.renderer import Renderer, RenderItem, RenderLayers, T_from_box, get_renderer  # noqa: E402

__all__ = ["Renderer", "RenderItem", "RenderLayers", "T_from_box", "get_renderer", "select_backend"]
