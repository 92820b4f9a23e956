"""augkit.placement and augkit.augment import without OpenGL / pyrender: only augkit.render
touches GL (STYLE.md), and it is imported when a frame is rendered."""

import subprocess
import sys

from tests.conftest import REPO


def test_placement_and_augment_import_without_gl():
    code = (
        "import sys\n"
        "for m in ('pyrender', 'OpenGL', 'torch'):\n"
        "    sys.modules[m] = None\n"
        "import augkit.placement, augkit.augment, augkit.augment.composite, augkit.augment.meshlib\n"
        "import cli.render_cmd\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
