"""``augkit`` — one click group; every command is options -> config -> one library call -> one line.

Heavy modules (numpy, cv2, torch, OpenGL) are imported inside command bodies so that
``augkit --help`` answers instantly.
"""

from __future__ import annotations

import sys

import click

from augkit.errors import AugkitError


class _Group(click.Group):
    """Turns every :class:`AugkitError` into one line on stderr and exit status 2."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except AugkitError as e:
            click.echo(f"augkit: error: {e}", err=True)
            sys.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="augkit")
def augkit() -> None:
    """Build synthetic-augmented KITTI datasets for monocular 3D car detection (ROI-10D)."""


def _register() -> None:
    # Each command module only imports click at module level.
    from cli import inspect_cmd

    augkit.add_command(inspect_cmd.inspect)
    # One module per stage; each defines ``register(group)``. A module not written yet is skipped.
    for name in ("evaluate_cmd", "shape_space_cmd", "annotate_cmd", "meshes_cmd", "render_cmd", "train_cmd"):
        try:
            mod = __import__(f"cli.{name}", fromlist=["register"])
        except ModuleNotFoundError as e:
            if e.name != f"cli.{name}":
                raise
            continue
        mod.register(augkit)


_register()


def main() -> None:
    augkit(prog_name="augkit")


if __name__ == "__main__":
    main()
