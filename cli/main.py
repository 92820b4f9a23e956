"""``augkit`` — one click group; every command is options -> config -> one library call -> one line.

Heavy modules (numpy, cv2, torch, OpenGL) are imported inside command bodies so that
``augkit --help`` answers instantly.
"""

from __future__ import annotations

import errno
import importlib
import os
import re
import sys
from pathlib import Path

import click

from augkit.errors import AugkitError

#: OS errors that a user's input causes (a path that does not exist, is not writable, is a
#: folder, a full disk). Anything else (and every other exception) is a bug and keeps its traceback.
_USER_ERRNOS = frozenset(
    getattr(errno, n)
    for n in (
        "ENOENT",
        "EACCES",
        "EPERM",
        "EROFS",
        "ENOSPC",
        "EDQUOT",
        "EISDIR",
        "ENOTDIR",
        "EEXIST",
        "ENAMETOOLONG",
        "ELOOP",
        "EFBIG",
        "ENOTEMPTY",
        "EXDEV",
    )
    if hasattr(errno, n)
)
# augkit.io.atomic_path writes ``.<stem>.<random>.tmp<suffix>`` beside the target first.
_ATOMIC_TMP = re.compile(r"^\.(?P<stem>.+)\.[A-Za-z0-9_]{8}\.tmp(?P<suffix>(\.[^.]*)?)$")


#: Top-level import names of each extra's packages (pyproject.toml's optional-dependencies;
#: tests/test_cli.py checks this table against it). A command that imports one of them on a
#: base install gets one line naming the extra to install instead of a traceback.
EXTRA_MODULES = {
    "shape": ("torch", "trimesh", "skimage"),
    "render": ("OpenGL", "pyglet", "freetype", "imageio", "networkx", "trimesh", "isal", "pyrender"),
    "train": ("torch",),
    "cluster": ("ray",),  # --executor ray (cli/options.py checks it before a stage starts)
}
#: The extra each command needs (a command's own extra is named first when it holds the module).
COMMAND_EXTRAS = {
    "shape-space": "shape",
    "annotate-shapes": "shape",
    "extract-meshes": "shape",
    "render": "render",
    "build-dataset": "all",
    "train": "train",
    "predict": "train",
    "experiment": "all",
}


def _absent(module: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(module) is None  # finds, does not import
    except (ImportError, ValueError):
        return True


def _check_extra(command: str, args) -> None:
    """Before a command of an extra runs (not for ``--help``): one line naming the extra when a
    package of it is not installed, instead of its input checks or a traceback later."""
    want = COMMAND_EXTRAS.get(command)
    if want is None or {"-h", "--help"} & set(args):
        return
    for extra in ("shape", "render") if want == "all" else (want,):
        missing = [m for m in EXTRA_MODULES[extra] if _absent(m)]
        if missing:
            from augkit.errors import MissingDependencyError

            raise MissingDependencyError(_extra_line(f"augkit {command}", want, missing[0]))


def _missing_extra_line(e: ModuleNotFoundError, command: str | None) -> str | None:
    """The one line for a module of an extra that is not installed, or None (not an extra's: a bug)."""
    top = (e.name or "").split(".")[0]
    have = [x for x, mods in EXTRA_MODULES.items() if top in mods]
    if not have:
        return None
    want = COMMAND_EXTRAS.get(command or "")
    extra = want if want == "all" or want in have else have[0]
    return _extra_line(f"augkit {command}" if command else "this command", extra, top)


def _extra_line(who: str, extra: str, module: str) -> str:
    return f"{who} needs the '{extra}' extra (no module named {module!r}): pip install 'augkit[{extra}]'"


def _user_os_error(e: OSError) -> str | None:
    """The one line for an OSError a user caused, or None when it looks like a bug."""
    if e.errno not in _USER_ERRNOS or (
        e.filename is None and e.errno not in (errno.ENOSPC, getattr(errno, "EDQUOT", -1))
    ):
        return None
    name = e.filename
    if name is not None:
        p = Path(os.fsdecode(name))
        m = _ATOMIC_TMP.match(p.name)
        if m:  # name the file the user asked for, not the temporary beside it
            name = p.with_name(m["stem"] + m["suffix"])
            return f"cannot write {name}: {e.strerror}"
    what = e.strerror or str(e)
    if e.filename2 is not None:
        return f"{os.fsdecode(e.filename)} -> {os.fsdecode(e.filename2)}: {what}"
    return f"{os.fsdecode(name)}: {what}" if name is not None else what


class _Group(click.Group):
    """Turns every user-caused failure into one line on stderr and exit status 2.

    :class:`AugkitError` (bad input, named by the library), user-caused ``OSError``
    (missing or unwritable paths, a full disk) and a missing module of an extra (a base
    install running ``render``: the extra to install) become ``augkit: error: ...``; click's usage
    errors are shortened to one line by :func:`main`. Every other exception is a bug and keeps
    its traceback.
    """

    def resolve_command(self, ctx, args):
        name, cmd, rest = super().resolve_command(ctx, args)
        if ctx.parent is None and name is not None:
            _check_extra(name, rest)
        return name, cmd, rest

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except AugkitError as e:
            # One line even when the message quotes a multi-line library message.
            click.echo("augkit: error: " + "; ".join(ln.strip() for ln in str(e).splitlines() if ln.strip()), err=True)
            sys.exit(2)
        except ModuleNotFoundError as e:
            line = _missing_extra_line(e, ctx.invoked_subcommand)
            if line is None:
                raise
            click.echo(f"augkit: error: {line}", err=True)
            sys.exit(2)
        except OSError as e:
            line = _user_os_error(e)
            if line is None:
                raise
            click.echo(f"augkit: error: {line}", err=True)
            sys.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="augkit")
def augkit() -> None:
    """Build synthetic-augmented KITTI datasets for monocular 3D car detection (ROI-10D)."""


def _register() -> None:
    # Each command module only imports click at module level.
    from cli import inspect_cmd

    augkit.add_command(inspect_cmd.inspect)
    # One module per stage; each defines ``register(group)``.
    for name in (
        "evaluate_cmd",
        "shape_space_cmd",
        "annotate_cmd",
        "meshes_cmd",
        "render_cmd",
        "train_cmd",
        "experiment_cmd",
    ):
        importlib.import_module(f"cli.{name}").register(augkit)


_register()


def main(argv: list[str] | None = None) -> None:
    """Entry point: click's usage errors (bad option, value, missing argument) as one line, exit 2."""
    try:
        rv = augkit.main(args=argv, prog_name="augkit", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("augkit: aborted", err=True)
        sys.exit(130)
    except click.ClickException as e:
        where = e.ctx.command_path if getattr(e, "ctx", None) is not None else "augkit"
        msg = " ".join(e.format_message().split())
        hint = f" (see '{where} --help')" if isinstance(e, click.UsageError) else ""
        click.echo(f"augkit: error: {where}: {msg}{hint}", err=True)
        sys.exit(2)
    sys.exit(rv if isinstance(rv, int) else 0)


if __name__ == "__main__":
    main()
