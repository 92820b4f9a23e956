"""The one small error hierarchy of augkit.

The CLI turns every :class:`AugkitError` into a single line on stderr and a non-zero exit;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import os


class AugkitError(Exception):
    """Base class of every error augkit raises on purpose (bad input, missing dependency)."""


class KittiFormatError(AugkitError, ValueError):
    """A KITTI file does not follow the format.

    The message names ``path:line`` (when the problem is on a line), what was found and
    what was expected.
    """

    def __init__(self, path: str | os.PathLike | None, message: str, line: int | None = None):
        self.path = None if path is None else os.fspath(path)
        self.line = line
        self.reason = message
        where = "<input>" if self.path is None else self.path
        if line is not None:
            where = f"{where}:{line}"
        super().__init__(f"{where}: {message}")

    def __reduce__(self):
        # Worker processes send exceptions back pickled; the default reduce would call
        # __init__ with the formatted message only.
        return (self.__class__, (self.path, self.reason, self.line))


class EmptyIsosurfaceError(AugkitError, ValueError):
    """A TSDF has no zero crossing, so marching cubes has no surface to extract."""


class MissingDependencyError(AugkitError, ImportError):
    """An optional heavy dependency is not installed; the message says how to install it."""


class ShapeSpaceError(AugkitError, ValueError):
    """A shape space file or asset is malformed or inconsistent."""


class EvaluationError(AugkitError, ValueError):
    """The evaluation cannot run on this input (no frames, unknown class, missing directory)."""


class AnnotateError(AugkitError, ValueError):
    """annotate-shapes cannot run on this input (bad SHAPES file, mismatching space, bad mask or option)."""


class MeshLibraryError(AugkitError, ValueError):
    """extract-meshes cannot build a mesh library (bad SHAPES file, or no mesh could be written)."""


class RenderError(AugkitError, ValueError):
    """render / build-dataset cannot run on this input (OUT inside ROOT, bad shard, settings that disagree with OUT)."""


class OptionError(AugkitError, ValueError):
    """A command-line value shared by several commands is malformed (``--frames``, ``--shard``)."""


class TrainConfigError(AugkitError, ValueError):
    """A trainer config or checkpoint does not fit (unknown key, wrong type, another model's checkpoint)."""


class TrainingDataError(AugkitError, ValueError):
    """The training data cannot train the model (no car in any frame, a non-finite loss)."""
