"""augkit — synthetic-augmented KITTI datasets for monocular 3D car detection.

Dependency direction (heavy dependencies at the top)::

    geometry (numpy) <- kitti <- shape / texture / placement <- render (pyrender, OpenGL)
                     <- augment <- train (torch)

``augkit.geometry`` and ``augkit.kitti`` import neither torch nor OpenGL.
"""

from augkit.errors import AugkitError, KittiFormatError

__version__ = "0.1.0"
__all__ = ["AugkitError", "KittiFormatError", "__version__"]
