"""The pipeline spine: one resumable stage runner and the executors it runs work items on.

A stage is a function from one work item (a frame) to its outputs plus a record; the runner owns
the resume journal, atomic writes, the settings file, the progress bar, thread settings and the
executor (:mod:`augkit.pipeline.executors`).
"""

from augkit.pipeline.executors import Executor, LocalExecutor, make_executor

__all__ = ["Executor", "LocalExecutor", "make_executor"]
