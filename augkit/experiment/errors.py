"""The experiment's error class."""

from augkit.errors import AugkitError


class ExperimentError(AugkitError, ValueError):
    """The experiment cannot run on this input (split, root, output folder, settings of a resume)."""
