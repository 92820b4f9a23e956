"""Experiments over the stages: ``augkit experiment ablation`` (ROI-10D's ablation, Table 3 and the
recall figure: baseline / lifting / lifting + synthetic on the Chen et al. train / val split).

An orchestrator above the stages: it calls their public APIs (augkit.build, augkit.train,
augkit.eval) and owns no algorithm of its own. Modules: :mod:`~augkit.experiment.splits` (the
bundled split lists, checks against ROOT), :mod:`~augkit.experiment.arms` (the arms as trainer
configs), :mod:`~augkit.experiment.ablation` (the resumable run), :mod:`~augkit.experiment.table`
(table.json / table.md / recall.png). See docs/experiment.md.
"""

from augkit.experiment.errors import ExperimentError

__all__ = ["ExperimentError"]
