"""Option spellings shared by the commands (issue 18): the shape space is ``--shape-space``
everywhere; extract-meshes' old ``--space`` still works, hidden from --help, with a notice.

Planted: extract-meshes' option renamed back to ``--space`` (visible): the spelling test
fails naming the command; the alias dropped on the floor (``space_path`` not set from it):
the alias test fails.
"""

import click
from click.testing import CliRunner

from cli.main import augkit


def _commands(group, prefix=""):
    for name, cmd in group.commands.items():
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, f"{prefix}{name} ")
        else:
            yield f"{prefix}{name}", cmd


def test_the_shape_space_is_spelled_the_same_everywhere():
    seen = {}
    for name, cmd in _commands(augkit):
        for p in cmd.params:
            if isinstance(p, click.Option) and not p.hidden and p.name == "space_path":
                seen[name] = p.opts
            elif isinstance(p, click.Option) and not p.hidden:
                assert not any(o.endswith("space") and o != "--shape-space" for o in p.opts), (name, p.opts)
    assert {"annotate-shapes", "extract-meshes", "build-dataset"} <= set(seen), seen
    assert all(opts == ["--shape-space"] for opts in seen.values()), seen


def test_extract_meshes_space_is_a_hidden_deprecated_alias(tmp_path):
    r = CliRunner()
    help_text = r.invoke(augkit, ["extract-meshes", "--help"]).output
    assert "--shape-space" in help_text and "--space " not in help_text
    common = [
        "extract-meshes",
        "--kitti",
        str(tmp_path),
        "--shapes",
        str(tmp_path / "S.jsonl"),
        "--out",
        str(tmp_path / "M"),
    ]
    both = r.invoke(augkit, [*common, "--space", "a.npz", "--shape-space", "b.npz"])
    assert both.exit_code == 2 and "give --shape-space once" in both.output
    # The alias is taken as the space: the run checks that file first (before the inputs).
    old = r.invoke(augkit, [*common, "--space", str(tmp_path / "none.npz")])
    assert "--space is deprecated, use --shape-space" in old.stderr
    assert "none.npz: no such shape space file" in old.stderr + old.output + str(old.exception)
    assert not (tmp_path / "M").exists()
