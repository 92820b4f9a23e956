"""``augkit experiment ablation``: the paper's ablation by one command (augkit.experiment)."""

from __future__ import annotations

import click

from cli.options import kitti_option


@click.group("experiment")
def experiment() -> None:
    """Experiments over the whole pipeline (docs/experiment.md)."""


def _seeds(ctx, param, value) -> tuple[int, ...]:
    try:
        seeds = tuple(int(s) for s in value.split(",") if s.strip())
    except ValueError:
        raise click.BadParameter(f"expected comma-separated integers, got {value!r}") from None
    if not seeds:
        raise click.BadParameter(f"expected at least one seed, got {value!r}")
    return seeds


@experiment.command("ablation")
@kitti_option(help="KITTI object root (holds training/, or is it) with the split's frames; never modified.")
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Experiment folder EXP: table.md, table.json, recall.png, runs.jsonl, runs/, aug/.",
)
@click.option(
    "--split",
    default="chen",
    show_default=True,
    help="chen (the bundled 3712 / 3769 train / val lists of Chen et al.) or FILE_TRAIN,FILE_VAL.",
)
@click.option(
    "--preset",
    type=click.Choice(["paper_gpu", "cpu_smoke"]),
    default="paper_gpu",
    show_default=True,
    help="Trainer preset of every run (augkit train --preset).",
)
@click.option(
    "--arms",
    default="baseline,lifting,lifting+synthetic",
    show_default=True,
    help="Comma-separated arms: baseline (per-term losses), lifting (the lifting loss), "
    "lifting+synthetic (lifting loss + the augmented set).",
)
@click.option("--seeds", default="0,1,2", show_default=True, callback=_seeds, help="Training seeds of every arm.")
@click.option(
    "--device",
    type=click.Choice(["cuda", "cpu"]),
    default="cuda",
    show_default=True,
    help="Where train and predict run (data loading and evaluation stay on the CPU).",
)
@click.option(
    "--num-cars",
    type=click.IntRange(min=1),
    default=3,
    show_default=True,
    help="Cars inserted per train frame in the augmented set (the paper: up to 3).",
)
@click.option(
    "--max-iters",
    type=click.IntRange(min=1),
    default=None,
    help="Iterations per run, the preset's schedule scaled to it (default: paper_gpu 200000, cpu_smoke 40).",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Processes of the augmented set's build (its bytes do not depend on it).",
)
@click.option(
    "--threads",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="torch CPU threads of train / predict (1 is fastest on a shared, loaded CPU).",
)
@click.option("--resume", is_flag=True, help="Continue the experiment in --out (same options); finished runs are kept.")
def ablation(
    kitti_root, out_dir, split, preset, arms, seeds, device, num_cars, max_iters, workers, threads, resume
) -> None:
    """baseline / lifting / lifting+synthetic, trained per seed, predicted on val, evaluated: the paper's table."""
    import os

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as render: BLAS threads spin against the workers
    from augkit.experiment.ablation import run_ablation
    from augkit.experiment.arms import parse_arms

    s = run_ablation(
        kitti_root,
        out_dir,
        split=split,
        preset=preset,
        arms=parse_arms(arms),
        seeds=seeds,
        device=device,
        num_cars=num_cars,
        max_iters=max_iters,
        resume=resume,
        threads=threads,
        workers=workers,
        echo=lambda m: click.echo(m, err=True),
    )
    click.echo(
        f"experiment ablation: {s.runs_done_now + s.runs_done_before} runs ({s.runs_done_before} done before) "
        f"in {s.seconds:.1f} s; wrote {s.out / 'table.md'}, {s.out / 'table.json'}, {s.out / 'recall.png'}"
    )


def register(group: click.Group) -> None:
    """Add ``experiment`` (with ``ablation``) to the ``augkit`` group."""
    group.add_command(experiment)
