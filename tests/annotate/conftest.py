import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def space_path() -> Path:
    """The shape space the annotate tests fit with: the bundled one (``AUGKIT_TEST_SPACE`` overrides it).

    Nothing in these tests depends on one particular space file.
    """
    from augkit.resources import bundled_space_path

    return Path(os.environ.get("AUGKIT_TEST_SPACE") or bundled_space_path())


@pytest.fixture(scope="session")
def space(space_path):
    from augkit.shape.space import ShapeSpace

    return ShapeSpace.load(space_path)
