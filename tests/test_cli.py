import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from augkit.kitti import read_image
from tests.conftest import KITTI_ROOT, REPO

AUGKIT = [sys.executable, "-m", "cli.main"]


def run(*args, **kw):
    return subprocess.run([*AUGKIT, *args], capture_output=True, text=True, cwd=REPO, **kw)


def test_help_is_fast():
    run("--help")  # warm the file cache
    t = time.perf_counter()
    r = run("--help")
    dt = time.perf_counter() - t
    assert r.returncode == 0 and "inspect" in r.stdout
    assert dt < 1.0, f"augkit --help took {dt:.2f} s"


def test_help_imports_nothing_heavy():
    code = (
        "import sys, cli.main; "
        "bad = [m for m in ('numpy', 'torch', 'cv2', 'OpenGL', 'trimesh') if m in sys.modules]; print(bad)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.stdout.strip() == "[]", r.stdout + r.stderr


def test_inspect_picture(tmp_path):
    out = tmp_path / "i.png"
    r = run("inspect", str(KITTI_ROOT), "--frame", "000008", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "10 objects, 17238 points" in r.stdout
    pic = read_image(out)
    assert pic.shape[1] == 1242 and pic.shape[0] > 375 + 300
    top = pic[:375]
    src = read_image(KITTI_ROOT / "training" / "image_2" / "000008.png")
    changed = (np.abs(top.astype(int) - src.astype(int)).sum(2) > 30).mean()
    assert 0.02 < changed < 0.6  # boxes and points drawn, image still visible
    # the car boxes are drawn in the car colour (BGR 0,200,255 -> RGB 255,200,0)
    car = (np.abs(top.astype(int) - [255, 200, 0]).sum(2) < 40).sum()
    assert car > 2000


@pytest.mark.parametrize(
    "mutate, msg",
    [
        (lambda r: (r / "training/velodyne/000008.bin").write_bytes(b"\0" * 17), "is not a multiple of 16"),
        (lambda r: (r / "training/calib/000008.txt").write_text("P0: 1 2 3\n"), "P0: expected 12 values, got 3"),
        (
            lambda r: (r / "training/label_2/000008.txt").write_text("Car 0 0\n"),
            "label_2/000008.txt:1: expected 15 columns, got 3",
        ),
        (lambda r: (r / "training/image_2/000008.png").write_bytes(b"nope"), "image does not decode"),
    ],
)
def test_inspect_bad_input_one_line(tmp_path, mutate, msg):
    import shutil

    root = tmp_path / "kitti"
    for sub, ext in (("image_2", "png"), ("calib", "txt"), ("label_2", "txt"), ("velodyne", "bin")):
        (root / "training" / sub).mkdir(parents=True)
        shutil.copy(KITTI_ROOT / "training" / sub / f"000008.{ext}", root / "training" / sub / f"000008.{ext}")
    mutate(root)
    out = tmp_path / "o.png"
    r = run("inspect", str(root), "--frame", "000008", "--out", str(out))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("augkit: error: ") and msg in lines[0], r.stderr
    assert not out.exists() and not list(tmp_path.glob(".o.*"))


# ---- no traceback for a user's mistake, for every command `augkit --help` lists -------------

import re  # noqa: E402

import click  # noqa: E402

# Every command `augkit --help` lists is held to the README's rule (one line, exit 2, no
# traceback, nothing left behind) for a missing input and an unwritable output: there is no
# allowance for a command that fails it (the old STRICT set let 7 of 11 fail as "expected").
MISSING = "/nonexistent/augkit-missing"
UNWRITABLE = "/proc/augkit-unwritable"
_OUT_NAME = re.compile(r"(^|_)(out|output|json|plot|png|preview|contact_sheet|export|save|dest|report)")


def _tiny_manifest(tmp: Path) -> list[str]:
    from augkit.shape.assets import write_manifest
    from augkit.shape.parametric import sample_family

    write_manifest([r for r, _ in sample_family(1, seed=0)], tmp.parent / "tiny_manifest.csv")
    return ["--models", str(tmp.parent / "tiny_manifest.csv"), "--steps", "1", "--grid", "16x16x16"]


#: Faster, valid settings for commands that would otherwise work for minutes before writing.
FAST = {"shape-space build": _tiny_manifest}


def _leaf_commands():
    from cli.main import augkit

    out = []

    def walk(cmd, path):
        if isinstance(cmd, click.Group):
            for name in sorted(cmd.commands):
                walk(cmd.commands[name], path + [name])
        else:
            out.append((" ".join(path), cmd))

    walk(augkit, [])
    return out


def _is_output(p: click.Parameter) -> bool:
    return isinstance(p.type, click.Path) and bool(_OUT_NAME.search(p.name or ""))


def _is_input(p: click.Parameter) -> bool:
    return isinstance(p.type, click.Path) and not _is_output(p)


def _sample(p: click.Parameter) -> str:
    t = p.type
    if isinstance(t, click.Choice):
        return str(t.choices[0])
    if isinstance(t, (click.IntRange, click.FloatRange)) and t.min is not None:
        return str(t.min if not t.min_open else t.min + 1)
    if isinstance(t, (click.types.IntParamType, click.types.FloatParamType)):
        return "1"
    return "000008"


def _args(cmd: click.Command, inputs: str, outputs: str, tmp: Path) -> list[str]:
    """Arguments filling every required parameter; inputs / outputs: 'missing', 'good', 'unwritable'."""
    args: list[str] = []
    for p in cmd.params:
        if isinstance(p, click.Option) and (p.is_flag or p.hidden or p.name == "help"):
            continue
        if _is_output(p):
            if not p.required and outputs != "unwritable":
                continue
            ext = ".png" if re.search("png|plot|preview|sheet", p.name) else ".json" if "json" in p.name else ""
            if getattr(p.type, "file_okay", True) and not getattr(p.type, "dir_okay", True):
                ext = ext or ".out"
            value = str(Path(UNWRITABLE if outputs == "unwritable" else tmp / "out") / f"x{ext}")
        elif _is_input(p):
            if inputs == "good" and not p.required:
                continue  # the default (bundled data) is a good input
            value = MISSING if inputs == "missing" else str(KITTI_ROOT)
        elif p.required:
            value = _sample(p)
        else:
            continue
        args += [value] if isinstance(p, click.Argument) else [p.opts[0], value]
    return args


def _check(name: str, r: subprocess.CompletedProcess | None, tmp: Path, what: str):
    if r is None:
        problem = "still running after 120 s (does it check its output before working?)"
    elif "Traceback" in r.stderr or r.returncode != 2:
        problem = f"exit {r.returncode}: " + " | ".join(r.stderr.strip().splitlines()[-3:])
    elif not r.stderr.strip().splitlines()[-1].startswith("augkit: error: "):
        problem = "last line is not 'augkit: error: ...': " + r.stderr.strip().splitlines()[-1]
    else:
        problem = None
    leftovers = sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file())
    if problem is None and leftovers:
        problem = f"left files behind: {leftovers}"
    if problem is None:
        return
    pytest.fail(f"augkit {name} with {what}: {problem}")


def _run_cmd(name, args, tmp):
    try:
        return subprocess.run(
            [*AUGKIT, *name.split(), *args],
            capture_output=True,
            text=True,
            cwd=tmp,
            timeout=120,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )
    except subprocess.TimeoutExpired:
        return None


LEAVES = _leaf_commands()


def test_every_stage_command_is_listed():
    """The parametrised checks below run on what `augkit --help` lists: a command module that
    fails to register would silently drop out of them."""
    assert {
        "inspect",
        "evaluate",
        "shape-space build",
        "shape-space show",
        "shape-space decode",
        "annotate-shapes",
        "extract-meshes",
        "render",
        "build-dataset",
        "train",
        "predict",
    } <= {n for n, _ in LEAVES}


@pytest.mark.parametrize("name, cmd", LEAVES, ids=[n for n, _ in LEAVES])
def test_missing_input_is_one_line_exit_2(tmp_path, name, cmd):
    args = _args(cmd, "missing", "good", tmp_path)
    if MISSING not in args:
        pytest.skip(f"augkit {name} has no path input")
    _check(
        name,
        _run_cmd(name, args + (FAST[name](tmp_path) if name in FAST else []), tmp_path),
        tmp_path,
        f"a missing input ({' '.join(args)})",
    )


@pytest.mark.parametrize("name, cmd", LEAVES, ids=[n for n, _ in LEAVES])
def test_unwritable_output_is_one_line_exit_2(tmp_path, name, cmd):
    args = _args(cmd, "good", "unwritable", tmp_path)
    if UNWRITABLE not in " ".join(args):
        pytest.skip(f"augkit {name} has no output path")
    _check(
        name,
        _run_cmd(name, args + (FAST[name](tmp_path) if name in FAST else []), tmp_path),
        tmp_path,
        f"an unwritable output ({' '.join(args)})",
    )


@pytest.mark.parametrize("name, cmd", LEAVES, ids=[n for n, _ in LEAVES])
def test_bad_option_and_bad_value_are_one_line_exit_2(tmp_path, name, cmd):
    r = _run_cmd(name, ["--no-such-option"], tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith(f"augkit: error: augkit {name}: No such option") and "--no-such-option" in r.stderr, (
        r.stderr
    )
    ints = [p for p in cmd.params if isinstance(p, click.Option) and isinstance(p.type, click.types.IntParamType)]
    if ints:
        r = _run_cmd(name, [ints[0].opts[0], "many"], tmp_path)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and "is not a valid integer" in r.stderr, r.stderr


def test_inspect_unwritable_output_and_missing_frame(tmp_path):
    r = run("inspect", "--frame", "000008", "--out", "/proc/x.png")
    assert r.returncode == 2 and r.stderr == "augkit: error: cannot write /proc/x.png: No such file or directory\n"
    r = run("inspect", str(KITTI_ROOT), "--frame", "000003", "--out", str(tmp_path / "x.png"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "000003.txt: calib file not found" in r.stderr
    r = run("inspect", str(KITTI_ROOT), "--frame", "000008", "--out", str(tmp_path))
    assert r.returncode == 2 and "is a directory" in r.stderr and r.stderr.count("\n") == 1
    r = run("inspect", "--frame", "000008", "--out", str(tmp_path / "x.pngx"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "expected an image file name (.png" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_bug_keeps_its_traceback():
    # Only user-caused failures are shortened: an unexpected exception is a bug and must show.
    code = (
        "import sys, cli.main as m\n"
        "from cli.inspect_cmd import inspect\n"
        "import augkit.viz.inspect as v\n"
        "v.render_inspect = lambda f: 1 / 0\n"
        "sys.argv = ['augkit', 'inspect', '--frame', '000008', '--out', '/tmp/never.png']\n"
        "m.main()\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 1 and "Traceback" in r.stderr and "ZeroDivisionError" in r.stderr
    from cli.main import _user_os_error

    assert _user_os_error(OSError(5, "Input/output error")) is None  # EIO, no file: not the user's
    assert _user_os_error(PermissionError(13, "Permission denied", "/root/x")) == "/root/x: Permission denied"


_PROBE = """
import sys
from cli.main import main
try:
    main(sys.argv[1:])
except SystemExit as e:
    heavy = sorted(m for m in ("torch", "pyrender", "OpenGL", "skimage", "trimesh") if m in sys.modules)
    print("EXIT", e.code, "HEAVY", ",".join(heavy) or "-")
"""


@pytest.mark.parametrize(
    "argv",
    [
        ["annotate-shapes", "--kitti", str(KITTI_ROOT), "--out", f"{UNWRITABLE}/SHAPES.jsonl"],
        [
            "extract-meshes",
            "--kitti",
            str(KITTI_ROOT),
            "--shapes",
            str(KITTI_ROOT / "PROVENANCE.md"),
            "--out",
            f"{UNWRITABLE}/M",
        ],
        ["render", "--kitti", str(KITTI_ROOT), "--meshes", str(KITTI_ROOT), "--out", f"{UNWRITABLE}/R"],
        ["build-dataset", "--kitti", str(KITTI_ROOT), "--out", f"{UNWRITABLE}/B"],
        ["train", "--data", str(KITTI_ROOT), "--out", f"{UNWRITABLE}/T"],
        ["shape-space", "build", "--out", f"{UNWRITABLE}/s.npz"],
    ],
    ids=lambda a: a[0] if a[0] != "shape-space" else "shape-space build",
)
def test_unwritable_output_fails_before_any_work(argv):
    """The slow commands probe their output before importing torch / GL or reading data."""
    r = subprocess.run([sys.executable, "-c", _PROBE, *argv], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.stdout.strip().endswith("EXIT 2 HEAVY -"), (r.stdout, r.stderr)
    assert r.stderr.strip().splitlines() == [
        f"augkit: error: {UNWRITABLE}: No such file or directory"
    ] or r.stderr.strip().startswith(f"augkit: error: {UNWRITABLE}/"), r.stderr


# ---- a base install (no extra) running a command of an extra ---------------------------------

#: Run augkit with the named top-level modules not importable (what a base `pip install .`
#: lacks); `make wheel-check` runs the same commands in a real base install.
_WITHOUT = """
import sys
BLOCK = set(sys.argv[1].split(","))
class _Absent:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCK:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, _Absent())
from cli.main import main
main(sys.argv[2:])
"""
_EXTRAS_ALL = "torch,trimesh,skimage,OpenGL,pyglet,freetype,imageio,networkx,six,isal,pyrender"


@pytest.mark.parametrize(
    "argv, extra",
    [
        (["shape-space", "show", "--out", "{tmp}/s.png"], "shape"),
        (["shape-space", "build", "--out", "{tmp}/s.npz"], "shape"),
        (["shape-space", "decode", "--latent", "0,0,0,0,0,0", "--out", "{tmp}/m.ply"], "shape"),
        (["annotate-shapes", "--kitti", str(KITTI_ROOT), "--out", "{tmp}/S.jsonl"], "shape"),
        (["extract-meshes", "--kitti", str(KITTI_ROOT), "--shapes", "{tmp}/S.jsonl", "--out", "{tmp}/M"], "shape"),
        (["render", "--kitti", str(KITTI_ROOT), "--meshes", "{tmp}/M", "--out", "{tmp}/R"], "render"),
        (["build-dataset", "--kitti", str(KITTI_ROOT), "--out", "{tmp}/B"], "all"),
        (["train", "--data", str(KITTI_ROOT), "--out", "{tmp}/T"], "train"),
        (["predict", "--checkpoint", "{tmp}/c.pt", "--data", str(KITTI_ROOT), "--out", "{tmp}/P"], "train"),
    ],
    ids=lambda a: " ".join(a[:2]) if a and a[0] == "shape-space" else a[0] if isinstance(a, list) else a,
)
def test_missing_extra_is_one_line_naming_it(tmp_path, argv, extra):
    """Planted bug this catches: no ModuleNotFoundError handling in cli.main (the old code: a
    traceback ending in ModuleNotFoundError, exit 1)."""
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    r = subprocess.run(
        [sys.executable, "-c", _WITHOUT, _EXTRAS_ALL, *argv], capture_output=True, text=True, cwd=REPO, timeout=60
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    first_absent = "OpenGL" if extra == "render" else "torch"  # the first module of the extra checked
    assert r.stderr.strip().splitlines() == [
        f"augkit: error: augkit {argv[0]} needs the '{extra}' extra (no module named '{first_absent}'): "
        f"pip install 'augkit[{extra}]'"
    ], r.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written
    # --help needs no extra
    r = subprocess.run(
        [sys.executable, "-c", _WITHOUT, _EXTRAS_ALL, *argv[: 2 if argv[0] == "shape-space" else 1], "--help"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert r.returncode == 0 and "Usage:" in r.stdout, r.stderr


def test_extra_missing_mid_command_and_a_bug_import():
    """A module of an extra missing only where a command imports it (past the up-front check,
    e.g. removed while the command runs) is one line naming the extra; a missing module that is
    no extra's is a bug and keeps its traceback."""
    from cli.main import _missing_extra_line

    line = _missing_extra_line(ModuleNotFoundError("No module named 'pyrender'", name="pyrender"), "render")
    assert line == "augkit render needs the 'render' extra (no module named 'pyrender'): pip install 'augkit[render]'"
    line = _missing_extra_line(ModuleNotFoundError("x", name="torch.nn"), "render")  # render importing torch
    assert line == "augkit render needs the 'shape' extra (no module named 'torch'): pip install 'augkit[shape]'"
    assert _missing_extra_line(ModuleNotFoundError("x", name="augkit.no_such_module"), "render") is None
    code = (
        "import sys, cli.main as m\n"
        "import augkit.viz.inspect as v\n"
        "def boom(f):\n    import augkit_no_such_module\n"
        "v.render_inspect = boom\n"
        "m.main(['inspect', '--frame', '000008', '--out', '/tmp/never.png'])\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 1 and "Traceback" in r.stderr and "augkit_no_such_module" in r.stderr


def test_extra_module_table_matches_pyproject():
    """cli.main.EXTRA_MODULES names the import names of pyproject's extras (so a package added
    to an extra cannot be forgotten by the missing-extra message)."""
    from cli.main import COMMAND_EXTRAS, EXTRA_MODULES
    from tests.test_layering import tomllib  # tomllib, or tomli on Python 3.10

    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    import_name = {
        "scikit-image": "skimage",
        "PyOpenGL": "OpenGL",
        "freetype-py": "freetype",
        "pillow": None,
        "pyrender2": "pyrender",
    }
    for extra, mods in EXTRA_MODULES.items():
        names = {re.split(r"[<>=!~ ;\[]", d, maxsplit=1)[0] for d in deps[extra]}
        want = {import_name.get(n, n) for n in names} - {None}  # pillow is a base dependency too
        assert want <= set(mods), (extra, want - set(mods))
    assert set(COMMAND_EXTRAS.values()) <= set(EXTRA_MODULES) | {"all"}
