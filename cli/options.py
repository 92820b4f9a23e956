"""Option groups shared by several commands: :func:`context_options` (options a command reads
back from the click context), and ``--executor local|ray`` / ``--ray-address ADDR``, where a
stage's frames run (:mod:`augkit.pipeline.executors`; annotate-shapes, extract-meshes, render
and build-dataset), read back with :func:`cli_executor`."""

from __future__ import annotations

import functools

import click

#: ``--kitti``'s help where a command says nothing more of the root.
KITTI_HELP = "KITTI object root (holds training/, or is it); never modified."


def kitti_option(dest: str = "kitti_root", help: str = KITTI_HELP):
    """``--kitti ROOT``, the input KITTI object root every dataset command takes (a folder;
    ``dest``: the function's parameter)."""
    return click.option("--kitti", dest, required=True, type=click.Path(file_okay=False), help=help)


def context_options(*options, passed: tuple[str, ...] = ()):
    """A decorator adding the click ``options`` (``click.option(...)`` decorators) to a command
    without passing their values to its function: the command reads them back from
    ``click.get_current_context().params`` (as :func:`cli_executor` does), so option groups
    shared by several commands keep the commands' signatures to their own options. The options
    named in ``passed`` (parameter names) still reach the function as arguments."""

    def decorate(f):
        @functools.wraps(f)
        def wrapper(*args, **kwargs):
            for name in names:
                kwargs.pop(name)
            return f(*args, **kwargs)

        before = len(getattr(wrapper, "__click_params__", ()))
        for option in reversed(options):
            wrapper = option(wrapper)
        names = [p.name for p in wrapper.__click_params__[before:] if p.name not in passed]
        return wrapper

    return decorate


#: ``--executor`` and ``--ray-address``; the command reads them with :func:`cli_executor`.
executor_options = context_options(
    click.option(
        "--executor",
        type=click.Choice(["local", "ray"]),
        default="local",
        show_default=True,
        help="local: --workers spawned processes here; ray: --workers Ray actors (extra 'cluster', "
        "docs/cluster.md). Output bytes do not depend on it.",
    ),
    click.option(
        "--ray-address",
        "ray_address",
        default=None,
        metavar="ADDR",
        help="--executor ray: the cluster to join (host:6379, ray://host:10001, auto; "
        "default: a local Ray with --workers CPUs). Nodes must share the output folder.",
    ),
)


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
