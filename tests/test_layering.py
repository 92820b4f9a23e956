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


# ---- dependencies: `inspect` / `evaluate` on the base install, every import declared ----------

import ast  # noqa: E402
import re  # noqa: E402

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10 (supported): the test extra installs tomli, the same parser under its old name
    import tomli as tomllib

#: Heavy packages the base install (`pip install augkit`, no extras) does not have.
NOT_IN_BASE = ("torch", "pyrender", "OpenGL", "trimesh", "skimage", "shapely", "pyglet", "rtree")
#: import name -> distribution name, where they differ.
DIST = {
    "cv2": "opencv-python-headless",
    "skimage": "scikit-image",
    "PIL": "pillow",
    "OpenGL": "PyOpenGL",
    "yaml": "PyYAML",
    "sklearn": "scikit-learn",
    "freetype": "freetype-py",
    "mpl_toolkits": "matplotlib",
}
#: Installed by the Makefile outside pyproject (pyrender 0.1.45 pins a PyOpenGL without OSMesa).
OUTSIDE_PYPROJECT = {"pyrender"}


def _pyproject():
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def _names(reqs):
    return {re.split(r"[<>=!~\[; ]", r, maxsplit=1)[0].strip().lower().replace("_", "-") for r in reqs}


def test_inspect_and_evaluate_run_without_torch_or_gl(tmp_path):
    golden = REPO / "tests" / "eval" / "golden"
    code = (
        "import sys\n"
        f"for m in {NOT_IN_BASE!r}:\n"
        "    sys.modules[m] = None  # any import of these now raises ImportError\n"
        "import cli.main\n"
        f"sys.argv = ['augkit', 'inspect', '--frame', '000008', '--out', {str(tmp_path / 'i.png')!r}]\n"
        "try:\n"
        "    cli.main.main()\n"
        "except SystemExit as e:\n"
        "    assert e.code == 0, e.code\n"
        f"sys.argv = ['augkit', 'evaluate', '--gt', {str(golden / 'gt')!r}, '--pred', {str(golden / 'pred')!r}]\n"
        "cli.main.main()\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "i.png").stat().st_size > 10_000 and "60 frames (0 without predictions)" in r.stdout


def test_base_dependencies_are_light_and_extras_cover_the_stages():
    proj = _pyproject()["project"]
    base = _names(proj["dependencies"])
    extras = {k: _names(v) for k, v in proj["optional-dependencies"].items()}
    assert not base & {"torch", "trimesh", "scikit-image", "pyopengl", "pyrender", "shapely"}, base
    assert {"shape", "render", "train", "all", "test"} <= set(extras)
    assert "torch" in extras["shape"] and "torch" in extras["train"] and "pyopengl" in extras["render"]
    assert any(
        r.replace(" ", "").startswith("augkit[")
        and {"shape", "render", "train"} <= set(r[r.index("[") + 1 : r.index("]")].replace(" ", "").split(","))
        for r in proj["optional-dependencies"]["all"]
    )
    assert proj["license"] == "MIT AND CC-BY-NC-SA-3.0 AND CC0-1.0"  # SPDX expression, not a table
    assert "numpy>=2" in [d.replace(" ", "").split(";")[0].split("#")[0] for d in proj["dependencies"]]


def test_every_third_party_import_is_declared():
    # Any module augkit or cli imports (at any depth) is a base or extra dependency, so that
    # `pip install .[all]` gives a working install: a helper adding an import adds its package.
    proj = _pyproject()["project"]
    declared = _names(proj["dependencies"])
    for reqs in proj["optional-dependencies"].values():
        declared |= _names(reqs)
    std = set(sys.stdlib_module_names)
    missing = {}
    for f in [*REPO.glob("augkit/**/*.py"), *REPO.glob("cli/*.py")]:
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods = [node.module]
            else:
                continue
            for m in mods:
                top = m.split(".")[0]
                if top in std or top in ("augkit", "cli") or top in OUTSIDE_PYPROJECT:
                    continue
                if DIST.get(top, top).lower().replace("_", "-") not in declared:
                    missing.setdefault(top, str(f.relative_to(REPO)))
    assert not missing, f"imported but in no dependency list of pyproject.toml: {missing}"


# ---- lab code apart (issue 18): augkit.lab serves bench/ and tests/, never the product -----------
#
# Planted once each, as a throwaway module beside the real ones: a function-local
# `from augkit.lab.pca_space import fit_pca` in augkit/shape/, `from ..lab import lidar_sim` in
# augkit/augment/, `importlib.import_module("augkit.lab.toy_meshlib")` and a function-local
# `from augkit import lab` in cli/, `from tests.eval import devkit_reference` and
# `sys.path.insert(0, "..")` in bench/: the tests below failed on each, naming file and line.


def _imported_modules(path, package):
    """(line, absolute module name) of every import in ``path`` (module level or inside a function;
    relative imports resolved against ``package``; importlib.import_module / __import__ of a
    constant string counted too)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out += [(node.lineno, mod)] + [(node.lineno, f"{mod}.{a.name}") for a in node.names]
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
            and getattr(node.func, "attr", getattr(node.func, "id", None)) in ("import_module", "__import__")
        ):
            out.append((node.lineno, node.args[0].value))
    return out


def _package_of(path):
    return ".".join(path.relative_to(REPO).parts[:-1])  # a module's package; an __init__'s own


def test_no_product_package_imports_the_lab():
    product = [
        f
        for f in [*REPO.glob("augkit/**/*.py"), *REPO.glob("cli/**/*.py")]
        if f.relative_to(REPO).parts[:2] != ("augkit", "lab")
    ]
    assert len(product) > 50
    bad = sorted(
        {
            f"{f.relative_to(REPO)}:{line}"
            for f in product
            for line, mod in _imported_modules(f, _package_of(f))
            if mod == "augkit.lab" or mod.startswith("augkit.lab.")
        }
    )
    assert not bad, "product code imports the lab package:\n" + "\n".join(bad)


def test_bench_imports_nothing_from_tests_and_does_not_patch_sys_path():
    benches = sorted(REPO.glob("bench/*.py"))
    assert benches
    bad = sorted(
        {
            f"{f.relative_to(REPO)}:{line}"
            for f in benches
            for line, mod in _imported_modules(f, "bench")
            if mod == "tests" or mod.startswith("tests.")
        }
    )
    assert not bad, "bench imports from tests/ (move it to augkit/lab):\n" + "\n".join(bad)
    # augkit and cli come from the installed (editable) package; the one sys.path entry a bench
    # may add is another checkout to measure beside this one (AUGKIT_BENCH_ROOT).
    for f in benches:
        src = f.read_text()
        for node in ast.walk(ast.parse(src, str(f))):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr in ("insert", "append")
                and ast.unparse(node.func.value) == "sys.path"
            ):
                assert "AUGKIT_BENCH_ROOT" in ast.unparse(node), (
                    f"{f.relative_to(REPO)}:{node.lineno}: sys.path patched"
                )


# ---- never-arrows of the layers (issue 18, item 7) ----------------------------------------------
#
# Planted once each, as a throwaway module beside the real ones, and seen to fail naming file and
# line: a function-local `from augkit.kitti import load_frame` in augkit/geometry/; `import
# OpenGL.GL` in augkit/placement/ and `from pyrender import Mesh` in cli/; a function-local
# `importlib.import_module("torch")` in augkit/augment/.

#: Top-level names of the GL stack (the ``render`` extra).
GL_MODULES = ("OpenGL", "pyrender", "pyrender2", "pyglet")
#: Where torch may be imported: the torch stages and the lab.
TORCH_PACKAGES = (
    ("augkit", "shape"),
    ("augkit", "train"),
    ("augkit", "lab"),
    ("augkit", "experiment"),
)  # the ablation orchestrator: CUDA check, torch version of each run
#: Known exceptions, file -> reason.
TORCH_ELSEWHERE = {
    "augkit/annotate/pipeline.py": "its worker initialiser sets torch's thread count for the shape-space decodes",
    "cli/train_cmd.py": "the train / predict commands run the torch trainer and report torch's device",
}


def _product_imports():
    """(file relative to REPO, line, module) of every import in augkit/ and cli/."""
    files = [*REPO.glob("augkit/**/*.py"), *REPO.glob("cli/**/*.py")]
    assert len(files) > 50
    return [(f.relative_to(REPO), line, mod) for f in files for line, mod in _imported_modules(f, _package_of(f))]


def test_geometry_imports_nothing_else_of_augkit():
    imports = _product_imports()
    assert any(rel.parts[:2] == ("augkit", "geometry") for rel, _, _ in imports)
    bad = sorted(
        {
            f"{rel}:{line} {mod}"
            for rel, line, mod in imports
            if rel.parts[:2] == ("augkit", "geometry")
            and mod.split(".")[0] in ("augkit", "cli", "tests")
            and not (mod == "augkit.geometry" or mod.startswith("augkit.geometry."))
        }
    )
    assert not bad, "augkit.geometry (the bottom layer, numpy only) imports other augkit code:\n" + "\n".join(bad)


def test_gl_is_imported_only_under_render():
    imports = _product_imports()
    gl = {(rel, line, mod) for rel, line, mod in imports if mod.split(".")[0] in GL_MODULES}
    assert any(rel.parts[:2] == ("augkit", "render") for rel, _, _ in gl)  # the rule sees the real ones
    bad = sorted({f"{rel}:{line} {mod}" for rel, line, mod in gl if rel.parts[:2] != ("augkit", "render")})
    assert not bad, "GL imported outside augkit/render:\n" + "\n".join(bad)


def test_torch_is_imported_only_by_shape_train_and_lab():
    imports = _product_imports()
    torch_users = {(rel, line) for rel, line, mod in imports if mod.split(".")[0] == "torch"}
    assert any(rel.parts[:2] == ("augkit", "train") for rel, _ in torch_users)
    bad = sorted(
        {
            f"{rel}:{line}"
            for rel, line in torch_users
            if rel.parts[:2] not in TORCH_PACKAGES and rel.as_posix() not in TORCH_ELSEWHERE
        }
    )
    assert not bad, "torch imported outside augkit/shape, augkit/train, augkit/lab:\n" + "\n".join(bad)
    # an exception that no longer imports torch is dropped from the list
    stale = set(TORCH_ELSEWHERE) - {rel.as_posix() for rel, _ in torch_users}
    assert not stale, f"TORCH_ELSEWHERE lists files that import no torch: {sorted(stale)}"


# ---- no import cycles among augkit / cli modules (issue 18, item 4) ------------------------------
#
# Every import counts, function-local ones included (a local import only hides a cycle from the
# interpreter, it does not remove it). Run on the pre-refactor tree (commit 6e1e4a3) the test
# fails naming exactly the two cycles issue 18 lists, each edge with its file:line:
# annotate.pipeline -> annotate.preview (pipeline.py:287) -> annotate.pipeline (preview.py:28),
# and shape.assets -> shape.parametric (assets.py:502) -> shape.assets (parametric.py:42).
# test_cycle_finder_sees_a_planted_cycle checks the finder itself on a throwaway package.

#: Genuine cycles left on purpose, as frozensets of the modules in them -> why. None today.
KNOWN_CYCLES: dict[frozenset, str] = {}


def _module_name(path, root):
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root, tops=("augkit", "cli")):
    """{module: {imported module: (file, line)}} over the .py files of ``root/<top>``, every
    import (module level or inside a function, relative ones resolved, importlib.import_module
    of a constant string). ``from a import b`` is an edge to ``a.b`` when that is a module,
    else to ``a``."""
    files = {_module_name(f, root): f for t in tops for f in (root / t).rglob("*.py")}
    graph = {}
    for mod, f in files.items():
        package = mod if f.name == "__init__.py" else mod.rpartition(".")[0]
        edges = graph.setdefault(mod, {})
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    src = ".".join(base + ([node.module] if node.module else []))
                else:
                    src = node.module or ""
                targets = [f"{src}.{a.name}" if f"{src}.{a.name}" in files else src for a in node.names]
            elif (
                isinstance(node, ast.Call)
                and node.args
                and isinstance(node.args[0], ast.Constant)
                and isinstance(node.args[0].value, str)
                and getattr(node.func, "attr", getattr(node.func, "id", None)) == "import_module"
            ):
                targets = [node.args[0].value]
            else:
                continue
            for t in targets:
                if t in files and t != mod:
                    edges.setdefault(t, (f.relative_to(root).as_posix(), node.lineno))
    return graph


def find_cycles(graph):
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    import sys as _sys

    _sys.setrecursionlimit(max(_sys.getrecursionlimit(), 10_000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def _describe(graph, comp):
    s = set(comp)
    return "\n".join(
        f"  {a} -> {b}  ({graph[a][b][0]}:{graph[a][b][1]})" for a in comp for b in sorted(graph[a]) if b in s
    )


def test_no_import_cycles():
    graph = import_graph(REPO)
    assert len(graph) > 50 and any(graph.values())
    cycles = [c for c in find_cycles(graph) if frozenset(c) not in KNOWN_CYCLES]
    assert not cycles, "import cycles (break them by moving the shared piece down):\n" + "\n\n".join(
        _describe(graph, c) for c in cycles
    )
    stale = set(KNOWN_CYCLES) - {frozenset(c) for c in find_cycles(graph)}
    assert not stale, f"KNOWN_CYCLES lists cycles that no longer exist: {stale}"


def test_cycle_finder_sees_a_planted_cycle(tmp_path):
    pkg = tmp_path / "augkit" / "sub"
    pkg.mkdir(parents=True)
    (tmp_path / "augkit" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("from augkit.sub.a import f\n")
    (pkg / "a.py").write_text("def f():\n    from .b import g  # hidden in a function\n    return g()\n")
    (pkg / "b.py").write_text("from augkit.sub import c\n\ndef g():\n    return c.h()\n")
    (pkg / "c.py").write_text("import numpy\nfrom augkit.sub.a import f as _f\n\ndef h():\n    return 1\n")
    (pkg / "d.py").write_text("from augkit.sub.c import h\n")
    graph = import_graph(tmp_path, tops=("augkit",))
    assert find_cycles(graph) == [["augkit.sub.a", "augkit.sub.b", "augkit.sub.c"]]
    assert graph["augkit.sub.a"]["augkit.sub.b"] == ("augkit/sub/a.py", 2)
    (pkg / "c.py").write_text("def h():\n    return 1\n")  # the cycle broken: none left
    assert find_cycles(import_graph(tmp_path, tops=("augkit",))) == []
