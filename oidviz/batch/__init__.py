"""Batch analysis of many datasets: what ``oidviz analyze PATH...`` runs.

* :mod:`oidviz.batch.plan` -- dataset files, directories and globs → tasks (file, trial id,
  settings), with the curated settings of each dataset's project file and ``--resume`` keys.
* :mod:`oidviz.batch.tasks` -- :func:`~oidviz.batch.tasks.run_task`: one task, in any process
  (it opens the HDF5 file itself), → :class:`oidviz.summary.TrialSummary` rows.
* :mod:`oidviz.batch.execute` -- run tasks in-process or on ``dask.distributed`` (a
  ``LocalCluster`` or an existing scheduler); results stream back as they finish.
* :mod:`oidviz.batch.table` -- the columnar outputs (Parquet, CSV, JSON) and the crash-safe
  part files that ``--resume`` reads.
* :mod:`oidviz.batch.shards` -- ``oidviz generate --shards``: a synthetic archive as K HDF5
  files written on the same executors.

``oidviz sweep`` (:mod:`oidviz.commands.sweep`) is the same path with one run per grid point.
"""
