"""Batch evaluation over datasets (``isur batch``), on Dask distributed.

The batch is the one place that runs every stage, so it lives under ``cli``
(only ``cli`` may import all stages):

- ``tasks``: what a task is (case x stage x planner x parameter set), its key,
  dataset discovery, and the stage adapters that call the stage libraries;
- ``store``: one result file per task, written atomically, keyed by the task key;
- ``runner``: the Dask orchestration (local spawned cluster or a scheduler address,
  per-task timeouts, worker deaths, clean interruption);
- ``report``: ``results.parquet``, ``results.csv`` and the offline ``report.html``.
"""

from cli.batching.tasks import BatchError, StageAdapter, Task, build_tasks, discover_cases, registry

__all__ = ["BatchError", "StageAdapter", "Task", "build_tasks", "discover_cases", "registry"]
