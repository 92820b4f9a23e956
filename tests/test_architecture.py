"""The layer diagram of docs/architecture.md, checked against the imports of the code.

The diagram is parsed from the doc itself (its first ``text`` block: ``row : package ...``,
lowest row last; the second block: allowed peer imports ``a -> b``; the third: which packages or
files may import each heavy dependency), so the picture a reader sees and the rule the test
enforces are one text. Every import counts: module level, inside functions, relative, and
``importlib.import_module`` of a constant string.

Planted once each, then reverted, every one made a test below fail naming file and line: a
function-local ``from augkit.annotate.records import read_records`` in augkit/train/data.py
(stage -> stage), ``from augkit.kitti import Calib`` in augkit/geometry/camera.py (down row ->
up row), ``import torch`` in augkit/placement/prior.py (heavy dependency outside its list), and
the row of ``texture`` moved below ``shape`` in a copy of the doc (texture -> shape then points up).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from tests.conftest import REPO

DOC = REPO / "docs" / "architecture.md"


def _blocks(text: str) -> list[list[str]]:
    return [b.strip().splitlines() for b in re.findall(r"```text\n(.*?)```", text, re.S)]


def parse_diagram(text: str):
    """(rank of each package: higher = upper row, allowed peer pairs, heavy dep -> allowed places)."""
    rows, peers, heavy = _blocks(text)[:3]
    rank = {}
    for r, line in enumerate(reversed(rows)):
        _, pkgs = line.split(":", 1)
        for p in pkgs.split():
            rank[p] = r
    pairs = {tuple(s.strip() for s in line.split("->")) for line in peers if "->" in line}
    deps = {}
    for line in heavy:
        name, places = line.split(":", 1)
        deps[name.strip()] = set(places.split())
    return rank, pairs, deps


def _source_unit(path: Path) -> tuple[str, str]:
    """(package of the diagram, dotted module) of a file of augkit/ or cli/."""
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts
    if parts[0] == "cli":
        return "cli", ".".join(parts)
    unit = parts[1] if len(parts) > 2 else parts[1]
    return unit, ".".join(p for p in parts if p != "__init__")


def imports_of(path: Path, module: str):
    """(line, absolute module name) of every import in ``path``."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                out.append((node.lineno, ".".join(base + ([node.module] if node.module else []))))
            elif node.module:
                out.append((node.lineno, node.module))
                if node.module == "augkit":  # from augkit import shape
                    out += [(node.lineno, f"augkit.{a.name}") for a in node.names]
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", None)) in ("import_module", "__import__")
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            out.append((node.lineno, node.args[0].value))
    return out


def _files():
    return sorted([*REPO.glob("augkit/**/*.py"), *REPO.glob("cli/*.py")])


def violations(text: str, files=None):
    rank, peers, deps = parse_diagram(text)
    bad = []
    for f in files or _files():
        unit, module = _source_unit(f)
        if unit == "__init__":
            continue
        rel = str(f.relative_to(REPO))
        src_rel = rel.removeprefix("augkit/")
        for line, mod in imports_of(f, module):
            parts = mod.split(".")
            where = f"{rel}:{line}"
            if parts[0] == "augkit" and len(parts) > 1:
                dst = parts[1]
                if dst == unit or dst not in rank and dst == "__init__":
                    continue
                if dst not in rank:
                    bad.append(f"{where}: imports augkit.{dst}, which is on no row of docs/architecture.md")
                elif unit not in rank:
                    bad.append(f"{where}: {unit} is on no row of docs/architecture.md")
                elif rank[dst] > rank[unit] or (rank[dst] == rank[unit] and (unit, dst) not in peers):
                    bad.append(f"{where}: {unit} imports {mod} ({dst} is not below {unit})")
            for dep, places in deps.items():
                if parts[0] == dep and unit not in places and src_rel not in places and rel not in places:
                    bad.append(f"{where}: imports {dep}, allowed only in {' '.join(sorted(places))}")
    return bad


def test_every_package_is_on_the_diagram():
    rank, _, _ = parse_diagram(DOC.read_text())
    units = {_source_unit(f)[0] for f in _files()} - {"__init__"}
    assert units <= set(rank), f"packages not on docs/architecture.md's diagram: {sorted(units - set(rank))}"


def test_imports_follow_the_diagram():
    bad = violations(DOC.read_text())
    assert not bad, "imports against docs/architecture.md:\n" + "\n".join(bad)


def test_planted_violations_are_caught(tmp_path):
    # A stage importing a stage, a base module importing up, and torch in placement: each caught.
    text = DOC.read_text()
    pkg = tmp_path / "augkit"
    for rel, code in {
        "train/x.py": "def f():\n    from augkit.annotate import records\n",
        "kitti/x.py": "from augkit.shape import space\n",
        "placement/x.py": "import torch\n",
    }.items():
        (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
        (pkg / rel).write_text(code)
    import tests.test_architecture as me

    old = me.REPO
    me.REPO = tmp_path
    try:
        bad = violations(text, sorted(pkg.glob("**/x.py")))
    finally:
        me.REPO = old
    joined = "\n".join(bad)
    assert "augkit/train/x.py:2: train imports augkit.annotate" in joined
    assert "augkit/kitti/x.py:1: kitti imports augkit.shape (shape is not below kitti)" in joined
    assert "augkit/placement/x.py:1: imports torch" in joined
    assert len(bad) == 3, bad


@pytest.mark.parametrize("name", ["README.md", "augkit/__init__.py"])
def test_the_diagram_is_in_one_place(name):
    # The README and the package docstring link to the diagram instead of drawing their own.
    text = (REPO / name).read_text()
    assert "docs/architecture.md" in text
    assert "<-" not in text and "←" not in text, f"{name} draws a layer chain of its own"
