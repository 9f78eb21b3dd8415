"""What a researcher asks for, in three kinds of module, each kind a folder:

- ``config/``: files into typed values, checked. One schema derived from ``sim``'s
  parameter tables (``schema``), values and axes (``values``), the sweep file
  (``sweep_file``) and its sections (``protocol_config``, ``tune_config``,
  ``population``, ``targets``), experiment files (``experiment_file``), and the
  expansion of a sweep into the rows the engine runs (``grid``).
- ``commands/``: one module per thing a user runs, each a short story: read the
  config, start a run directory (``store.rundir.start``), run batches through
  ``sim.batch``, write. ``sweep``, ``tune`` (with its optimiser ``optim`` and its
  held-out check ``tune_eval``), ``experiment`` (``absynth paper`` and ``absynth
  experiment``; ``experiment_population`` for ``--subjects N``), ``sensitivity``,
  ``global_sensitivity``, ``simulate``.
- ``analysis/``: functions of finished data, no files and no compiled programs:
  the claims and their checks, statistics, coupling identification,
  reachability, variability (UCM), after-effects.

config and analysis import nothing from commands; nothing here imports ``cli``.
"""
