"""``--executor local|ray`` and ``--ray-address ADDR``: where a stage's frames run
(:mod:`augkit.pipeline.executors`). Shared by annotate-shapes, extract-meshes, render and
build-dataset; the command reads them back with :func:`cli_executor`."""

from __future__ import annotations

import functools

import click


def executor_options(f):
    """Add ``--executor`` and ``--ray-address`` to a command (not passed to its function)."""

    @functools.wraps(f)
    def wrapper(*args, executor, ray_address, **kwargs):
        return f(*args, **kwargs)

    wrapper = click.option(
        "--ray-address",
        "ray_address",
        default=None,
        metavar="ADDR",
        help="--executor ray: the cluster to join (host:6379, ray://host:10001, auto; "
        "default: a local Ray with --workers CPUs). Nodes must share the output folder.",
    )(wrapper)
    return click.option(
        "--executor",
        type=click.Choice(["local", "ray"]),
        default="local",
        show_default=True,
        help="local: --workers spawned processes here; ray: --workers Ray actors (extra 'cluster', "
        "docs/cluster.md). Output bytes do not depend on it.",
    )(wrapper)


def cli_executor(workers: int):
    """The executor of the running command's ``--executor`` / ``--ray-address`` / ``--workers``."""
    ctx = click.get_current_context()
    kind, address = ctx.params["executor"], ctx.params["ray_address"]
    if address is not None and kind != "ray":
        raise click.UsageError("--ray-address needs --executor ray", ctx=ctx)
    if kind == "ray":
        from cli.main import _absent, _extra_line

        if _absent("ray"):
            from augkit.errors import MissingDependencyError

            raise MissingDependencyError(_extra_line(f"augkit {ctx.info_name}", "cluster", "ray"))
    from augkit.pipeline.executors import make_executor

    return make_executor(kind, workers, address=address)
