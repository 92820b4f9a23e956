"""geometry and kitti import neither torch nor OpenGL nor pyrender (STYLE.md)."""

import subprocess
import sys

from tests.conftest import REPO


def test_geometry_and_kitti_import_without_heavy_deps():
    code = (
        "import sys\n"
        "for m in ('torch', 'pyrender', 'OpenGL', 'trimesh', 'skimage'):\n"
        "    sys.modules[m] = None  # any import of these now raises ImportError\n"
        "import augkit.geometry, augkit.kitti\n"
        "from augkit.kitti import load_frame\n"
        "f = load_frame('data/kitti', '000008')\n"
        "print(len(f.labels))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0 and r.stdout.strip() == "10", r.stderr
