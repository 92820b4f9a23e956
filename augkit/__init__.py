"""augkit — synthetic-augmented KITTI datasets for monocular 3D car detection.

The layers (geometry at the bottom, the stages and the CLI on top), and the rule that a stage
never imports another stage, are drawn once, in docs/architecture.md, and checked by
tests/test_architecture.py. ``augkit.geometry`` and ``augkit.kitti`` import neither torch nor OpenGL.
"""

from augkit.errors import AugkitError, KittiFormatError

__version__ = "0.1.0"
__all__ = ["AugkitError", "KittiFormatError", "__version__"]
