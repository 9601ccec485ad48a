"""Parameter sweeps: a YAML sweep file -> validated points -> batched runs -> results/<name>/.

Sweep file (every key validated; errors name the file and the key)::

    name: carpark_noise            # results go to <output.root>/<name>/
    base: ../carpark.yaml          # config the points start from (relative to this file;
                                   # optional: the schema defaults)
    set: [data.max_time_s=112]     # optional KEY=VALUE overrides applied to the base
    data: carpark                  # optional dataset spec (= --set data.spec=...)
    method: grid                   # grid (cartesian product) | random
    num_points: 64                 # random only: how many points
    seed: 0                        # random only: sampling seed
    seeds: [0, 1, 2]               # optional: simulator seeds (sim.seed), crossed with every point
    points_per_chunk: 64           # optional: points per batched call (--points-per-chunk wins)
    metrics: [landmark_rmse_m, ate_rmse_m]   # summary keys to rank; {nees_inside: max} to maximise
    params:
      noise.range_std_m: [0.05, 0.1, 0.2]           # grid: a list of values
      noise.control_std[1]: {logspace: [2, 20, 4]}  # grid: linspace/logspace [lo, hi, n]
      noise.bearing_std_deg: {loguniform: [0.3, 3]} # random: uniform, loguniform, int [lo, hi], choice [...]

A key may name a whole tuple-valued field (``noise.control_std: [[0.5, 5], [1, 10]]``)
or one element of it (``noise.control_std[1]``). Every point's config is built and
validated by the config loader (as :func:`dslam.config.replace_path` does) before
anything runs.

Execution: the keys in :data:`dslam.experiments.batch.NUMERIC_KEYS` (noise stds,
gates) only change the filter's array leaves, so the points that agree in every
other swept key form one *group*: one data load, one compile, and chunks of
points evaluated as ONE vmap-batched (and device-sharded) call each. Any other
key (``motion.*``, ``filter.*``, ``assoc.mode``, ``data.*``, ``sim.*`` ...) starts a
new group. Sweeping a learning key (``train.*``, ``net.*``, ``loss.*``) makes every
point a separate training run (``dslam.learn.train``).

Outputs in ``results/<name>/``: ``points.csv`` (rewritten atomically after every
chunk; a re-run skips the points already in it), ``best.json``, ``plots/``,
``base_config.yaml`` (+ hash in ``sweep.json``), ``sweep.yaml`` (a copy of the file).

The code is in one module per job (every name stays importable from here):
:mod:`~dslam.experiments.sweep.spec` (the file, its validation, shared constants),
:mod:`~dslam.experiments.sweep.points` (grid / random points, groups),
:mod:`~dslam.experiments.sweep.table` (``points.csv``, rows, the best points),
:mod:`~dslam.experiments.sweep.report` (plots), :mod:`~dslam.experiments.sweep.progress`
(the progress bar) and :mod:`~dslam.experiments.sweep.runner` (running the groups, in this
process or on workers). Monkeypatch a name in the module that uses it (e.g.
``dslam.experiments.sweep.runner.summary_row``).
"""

from dslam.experiments.sweep.spec import (  # noqa: F401
    DEFAULT_METRICS,
    DEFAULT_POINTS_PER_CHUNK,
    GRID_FORMS,
    LEAD_COLUMNS,
    MAXIMIZE,
    METHODS,
    Metric,
    Param,
    Point,
    RANDOM_FORMS,
    SEED_KEY,
    SUMMARY_KEYS,
    SweepError,
    SweepSpec,
    TIMING_KEYS,
    TOP_KEYS,
    TRAIN_PREFIXES,
    _INDEXED,
    _fail,
    _is_number,
    _log_spaced,
    _parse_metrics,
    _parse_param,
    _round,
    _suggest,
    format_value,
    load_sweep,
    parse_key,
)
from dslam.experiments.sweep.points import (  # noqa: F401
    _path_of,
    _plain,
    apply_values,
    expand,
    group_label,
    group_points,
    sample,
)
from dslam.experiments.sweep.table import (  # noqa: F401
    _cell_value,
    _defined,
    _float,
    best_points,
    columns_for,
    read_points_csv,
    summary_row,
    write_points_csv,
)
from dslam.experiments.sweep.report import (  # noqa: F401
    write_plots,
)
from dslam.experiments.sweep.progress import (  # noqa: F401
    Progress,
)
from dslam.experiments.sweep.runner import (  # noqa: F401
    SweepResult,
    _EVALUATORS,
    _MAX_EVALUATORS,
    _WORKER_DATA,
    _agree_on_pending,
    _quiet,
    _run_group,
    _run_group_on_workers,
    _train_entry,
    default_out_dir,
    evaluate_chunk,
    evaluate_chunk_task,
    group_evaluator,
    run_sweep,
)

__all__ = [
    "DEFAULT_METRICS",
    "DEFAULT_POINTS_PER_CHUNK",
    "GRID_FORMS",
    "LEAD_COLUMNS",
    "MAXIMIZE",
    "METHODS",
    "Metric",
    "Param",
    "Point",
    "Progress",
    "RANDOM_FORMS",
    "SEED_KEY",
    "SUMMARY_KEYS",
    "SweepError",
    "SweepResult",
    "SweepSpec",
    "TIMING_KEYS",
    "TOP_KEYS",
    "TRAIN_PREFIXES",
    "apply_values",
    "best_points",
    "columns_for",
    "default_out_dir",
    "evaluate_chunk",
    "evaluate_chunk_task",
    "expand",
    "format_value",
    "group_evaluator",
    "group_label",
    "group_points",
    "load_sweep",
    "parse_key",
    "read_points_csv",
    "run_sweep",
    "sample",
    "summary_row",
    "write_plots",
    "write_points_csv",
]
