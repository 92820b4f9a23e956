"""One field-doc style for the dataclasses of augkit (issue 18): a field is documented by an
attribute docstring right below it (what Sphinx autodoc reads, and what most fields used), not
by a ``#:`` comment above it, and no field carries both.

Planted: one `#:` comment put back above LidarConfig.mode: the test fails naming
augkit/augment/lidar.py and the line.
"""

import ast

from tests.conftest import REPO


def _dataclasses(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef) and any("dataclass" in ast.unparse(d) for d in node.decorator_list):
            yield node


def test_dataclass_fields_use_attribute_docstrings():
    bad, n_doc = [], 0
    files = sorted(REPO.glob("augkit/**/*.py"))
    assert len(files) > 50
    for f in files:
        src = f.read_text()
        lines = src.splitlines()
        for cls in _dataclasses(ast.parse(src, str(f))):
            for i, st in enumerate(cls.body):
                if not isinstance(st, ast.AnnAssign):
                    continue
                nxt = cls.body[i + 1] if i + 1 < len(cls.body) else None
                n_doc += isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                if lines[st.lineno - 2].strip().startswith("#:"):
                    bad.append(f"{f.relative_to(REPO)}:{st.lineno - 1} {cls.name}.{ast.unparse(st.target)}")
    assert n_doc > 200  # the rule sees the documented fields
    assert not bad, "field documented by a `#:` comment (use a docstring below the field):\n" + "\n".join(bad)
