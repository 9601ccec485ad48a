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
"""

from __future__ import annotations

import csv
import difflib
import io
import itertools
import math
import numbers
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from dslam.config import (ConfigError, apply_overrides, config_from_dict, config_hash, config_to_dict, dump_config,
                          flat_keys, load_yaml_tree, parse_yaml_value)
from dslam.config.loader import read_config_text
from dslam.experiments.batch import is_numeric_key
from dslam.io import write_json, write_text

# --------------------------------------------------------------------------- constants

TOP_KEYS = ("name", "base", "set", "data", "method", "num_points", "seed", "seeds", "points_per_chunk",
            "metrics", "params", "description")
METHODS = ("grid", "random")
GRID_FORMS = ("values", "linspace", "logspace")
RANDOM_FORMS = ("uniform", "loguniform", "int", "choice")
DEFAULT_METRICS = ("landmark_rmse_m", "ate_rmse_m")
DEFAULT_POINTS_PER_CHUNK = 64
TRAIN_PREFIXES = ("train.", "net.", "loss.")
SEED_KEY = "sim.seed"

#: Summary keys of :func:`dslam.experiments.run.summarize` (plus ``reference_*`` variants).
SUMMARY_KEYS = (
    "dataset", "steps", "ate_rmse_m", "ate_max_m", "ate_aligned_rmse_m", "ate_aligned_max_m", "ate_heading_rmse_deg",
    "ate_last30_rmse_m", "ate_last30_aligned_rmse_m",
    "ate_n", "landmark_rmse_m", "landmark_mean_m", "landmark_max_m", "landmark_aligned_rmse_m", "landmarks_true",
    "landmarks_matched", "landmarks_missed", "landmarks_spurious", "landmarks_estimated", "nees_mean", "nees_lo",
    "nees_hi", "nees_inside", "nees_dof", "nees_last30_mean", "nees_last30_inside", "nis_mean", "nis_lo", "nis_hi",
    "obs_update", "obs_new", "obs_ambiguous", "obs_dropped", "obs_rejected", "obs_deferred", "obs_iterated",
    "runtime_s", "compile_s", "steps_per_s",
)
#: Metrics ranked by their maximum (everything else: minimum).
MAXIMIZE = frozenset({"landmarks_matched", "reference_landmarks_matched", "nees_inside", "nees_last30_inside",
                      "steps_per_s", "landmarks_estimated"})
#: Timing columns: they differ between runs (excluded when comparing results).
TIMING_KEYS = ("runtime_s", "compile_s", "steps_per_s")
#: Fixed leading columns of points.csv (then the swept keys, then the metrics).
LEAD_COLUMNS = ("point", "group", "status", "config_hash")

_INDEXED = re.compile(r"^(?P<path>[A-Za-z_][A-Za-z0-9_.]*)\[(?P<index>-?\d+)\]$")


class SweepError(RuntimeError):
    """A sweep that cannot run (missing training entry point, inconsistent results folder)."""


# --------------------------------------------------------------------------- spec


@dataclass(frozen=True)
class Param:
    """One swept key.

    ``key`` as written (``noise.control_std[1]``); ``path`` the config key; ``index``
    the tuple element or None; ``values`` (grid) or ``dist`` = (form, args) (random);
    ``log``: plot on a log x axis.
    """

    key: str
    path: str
    index: Optional[int]
    values: Optional[tuple] = None
    dist: Optional[tuple] = None
    log: bool = False

    @property
    def numeric(self) -> bool:
        return is_numeric_key(self.path)

    @property
    def training(self) -> bool:
        return self.path.startswith(TRAIN_PREFIXES)


@dataclass(frozen=True)
class Metric:
    name: str
    maximize: bool = False


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file (``base_cfg``: the resolved base config, overrides applied)."""

    name: str
    source: str
    text: str
    base_cfg: Any
    method: str
    params: tuple
    metrics: tuple
    num_points: Optional[int] = None
    seed: int = 0
    seeds: Optional[tuple] = None
    points_per_chunk: Optional[int] = None
    description: str = ""

    @property
    def keys(self) -> list:
        """Swept keys in column order (seeds last, as ``sim.seed``)."""
        return [p.key for p in self.params] + ([SEED_KEY] if self.seeds is not None else [])

    @property
    def training(self) -> bool:
        return any(p.training for p in self.params)


@dataclass(frozen=True)
class Point:
    """One point: its index, swept values (key -> value), validated config and group label."""

    index: int
    values: dict
    cfg: Any
    group: str
    training: bool = False

    @property
    def cells(self) -> tuple:
        """The swept values as CSV cells (the resume key, with the group)."""
        return tuple(format_value(v) for v in self.values.values())


def _fail(source: str, message: str):
    raise ConfigError(f"{source}: {message}")


def _suggest(name: str, options: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, list(options), n=1)
    return f" (did you mean '{close[0]}'?)" if close else f" (valid: {', '.join(options)})"


def _is_number(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def parse_key(key: str, base_cfg, source: str) -> tuple[str, Optional[int]]:
    """``noise.control_std[1] -> ("noise.control_std", 1)``; checks the key against the schema."""
    if not isinstance(key, str) or not key:
        _fail(source, f"params: keys must be dotted config keys, got {key!r}")
    m = _INDEXED.match(key)
    path, index = (m.group("path"), int(m.group("index"))) if m else (key, None)
    if "[" in path or "]" in path:
        _fail(source, f"params: malformed key '{key}' (index syntax: noise.control_std[1])")
    flat = flat_keys(base_cfg)
    if path not in flat:
        sections = {k.split(".")[0] for k in flat}
        if path in sections:
            _fail(source, f"params: '{path}' is a section; sweep its keys (e.g. '{next(k for k in flat if k.startswith(path + '.'))}')")
        _fail(source, f"params: unknown config key '{path}'{_suggest(path, list(flat))}")
    if path == "name" or path.startswith("output."):
        _fail(source, f"params: '{path}' does not change results and cannot be swept")
    if index is not None:
        cur = flat[path]
        if not isinstance(cur, tuple):
            _fail(source, f"params: '{key}': '{path}' is not a list-valued key, so it has no elements")
        if not -len(cur) <= index < len(cur):
            _fail(source, f"params: '{key}': index {index} out of range ('{path}' has {len(cur)} elements "
                          f"in the base config)")
        index %= len(cur)
    return path, index


def _log_spaced(values) -> bool:
    """Plot hint: positive numbers spanning >= 3x that are more evenly spaced in log than linearly."""
    v = sorted({float(x) for x in values if _is_number(x)})
    if len(v) < 2 or v[0] <= 0 or v[-1] / v[0] < 3:
        return False
    if len(v) == 2:
        return v[1] / v[0] >= 10
    cv = lambda d: float(np.std(d) / np.mean(d))  # noqa: E731
    return cv(np.diff(np.log(v))) < cv(np.diff(v))


def _round(x, digits: int = 6) -> float:
    """Grid values of linspace/logspace to ``digits`` significant digits (readable cells)."""
    return float(f"{float(x):.{digits}g}")


def _parse_param(key, spec, method: str, base_cfg, source: str) -> Param:
    path, index = parse_key(key, base_cfg, source)
    where = f"params.{key}"
    if isinstance(spec, dict):
        if len(spec) != 1:
            _fail(source, f"{where}: a distribution is a mapping with one key "
                          f"({', '.join(GRID_FORMS if method == 'grid' else RANDOM_FORMS)}), got {len(spec)} keys")
        form, args = next(iter(spec.items()))
        form = str(form)
        allowed = GRID_FORMS if method == "grid" else RANDOM_FORMS
        if form not in allowed:
            other = RANDOM_FORMS if method == "grid" else GRID_FORMS
            hint = (f" ('{form}' is for method: {'random' if method == 'grid' else 'grid'})" if form in other
                    else _suggest(form, allowed))
            _fail(source, f"{where}: unknown distribution '{form}' for method: {method}{hint}")
        if form in ("values", "choice"):
            if not isinstance(args, list) or not args:
                _fail(source, f"{where}: {form} needs a non-empty list of values")
            vals = tuple(args)
            return (Param(key, path, index, values=vals, log=_log_spaced(vals)) if form == "values"
                    else Param(key, path, index, dist=("choice", vals), log=_log_spaced(vals)))
        if form in ("linspace", "logspace"):
            if not (isinstance(args, list) and len(args) == 3 and all(_is_number(a) for a in args)
                    and float(args[2]).is_integer() and args[2] >= 1):
                _fail(source, f"{where}: {form} needs [lo, hi, n] (numbers, n a positive integer), got {args!r}")
            lo, hi, n = float(args[0]), float(args[1]), int(args[2])
            if form == "logspace":
                if lo <= 0 or hi <= 0:
                    _fail(source, f"{where}: logspace needs lo > 0 and hi > 0, got [{lo}, {hi}]")
                vals = tuple(_round(x) for x in np.geomspace(lo, hi, n))
            else:
                vals = tuple(_round(x) for x in np.linspace(lo, hi, n))
            return Param(key, path, index, values=vals, log=form == "logspace")
        # uniform / loguniform / int
        if not (isinstance(args, list) and len(args) == 2 and all(_is_number(a) for a in args)):
            _fail(source, f"{where}: {form} needs [lo, hi] (two numbers), got {args!r}")
        lo, hi = args
        if not lo <= hi:
            _fail(source, f"{where}: {form} needs lo <= hi, got [{lo}, {hi}]")
        if form == "loguniform" and lo <= 0:
            _fail(source, f"{where}: loguniform needs lo > 0, got {lo}")
        if form == "int" and not (float(lo).is_integer() and float(hi).is_integer()):
            _fail(source, f"{where}: int needs integer bounds, got [{lo}, {hi}]")
        if form == "int":
            lo, hi = int(lo), int(hi)
        else:
            lo, hi = float(lo), float(hi)
        return Param(key, path, index, dist=(form, (lo, hi)), log=form == "loguniform")
    if isinstance(spec, list):
        if not spec:
            _fail(source, f"{where}: empty list of values")
        vals = tuple(spec)
        if method == "grid":
            return Param(key, path, index, values=vals, log=_log_spaced(vals))
        return Param(key, path, index, dist=("choice", vals), log=_log_spaced(vals))
    forms = "a list of values or {linspace|logspace: [lo, hi, n]}" if method == "grid" else \
        "{uniform|loguniform|int: [lo, hi]}, {choice: [...]} or a list of values"
    _fail(source, f"{where}: expected {forms}, got {spec!r}")


def _parse_metrics(raw, source: str, training: bool) -> tuple:
    if raw is None:
        return tuple(Metric(m, m in MAXIMIZE) for m in DEFAULT_METRICS)
    if isinstance(raw, str):
        raw = [raw]
    if not isinstance(raw, list) or not raw:
        _fail(source, f"metrics: expected a non-empty list of summary keys, got {raw!r}")
    out = []
    for item in raw:
        if isinstance(item, dict) and len(item) == 1:
            name, direction = next(iter(item.items()))
            if direction not in ("min", "max"):
                _fail(source, f"metrics: {name}: direction must be min or max, got {direction!r}")
            maximize = direction == "max"
        elif isinstance(item, str):
            name, maximize = item, item in MAXIMIZE
        else:
            _fail(source, f"metrics: entries are summary keys or {{key: min|max}}, got {item!r}")
        name = str(name)
        if not training and name not in SUMMARY_KEYS and not name.startswith("reference_"):
            _fail(source, f"metrics: unknown summary key '{name}'{_suggest(name, SUMMARY_KEYS)}")
        out.append(Metric(name, maximize))
    return tuple(out)


def load_sweep(path, overrides: Sequence[str] = (), data: Optional[str] = None) -> SweepSpec:
    """Read and validate a sweep file; ``overrides`` (``--set``) and ``data`` (``--data``)
    apply to the base config on top of the file's ``set:``/``data:``."""
    source = os.path.normpath(os.fspath(path))
    text = read_config_text(path, source, "sweep file")   # not found / a folder / binary / not UTF-8
    try:
        raw = parse_yaml_value(text)
    except Exception as exc:  # yaml.YAMLError
        _fail(source, f"invalid YAML: {exc}")
    if not isinstance(raw, dict):
        _fail(source, f"the top level must be a mapping, got {type(raw).__name__}")
    for k in raw:
        if k not in TOP_KEYS:
            _fail(source, f"unknown key '{k}'{_suggest(str(k), TOP_KEYS)}")
    if "params" not in raw or not isinstance(raw["params"], dict) or not raw["params"]:
        _fail(source, "params: expected a mapping of config keys to values (at least one key)")
    method = raw.get("method", "grid")
    if method not in METHODS:
        _fail(source, f"method = {method!r}: must be one of {', '.join(METHODS)}")

    # base config: file (relative to the sweep file) + set: + data: + CLI overrides
    base = raw.get("base")
    if base is None:
        tree = {}
    else:
        if not isinstance(base, str) or not base:
            _fail(source, f"base = {base!r}: expected the path of a config YAML (relative to the sweep file)")
        base_path = os.path.join(os.path.dirname(source), os.path.expanduser(base))
        if not os.path.exists(base_path):
            _fail(source, f"base config '{base}' not found (looked for {os.path.normpath(base_path)})")
        tree = load_yaml_tree(base_path)
    sets = raw.get("set") or []
    if isinstance(sets, str):
        sets = [sets]
    if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
        _fail(source, f"set: expected a list of KEY=VALUE strings, got {sets!r}")
    try:                                    # a bad entry is the file's, not a --set option's
        apply_overrides(tree, sets)
    except ConfigError as e:
        _fail(source, f"set: {str(e).replace('--set ', '', 1)}")
    ov = list(sets)
    file_data = raw.get("data")
    if file_data is not None:
        if not isinstance(file_data, str):
            _fail(source, f"data = {file_data!r}: expected a dataset spec string (e.g. carpark)")
        ov.append(f"data.spec={file_data}")
    ov += list(overrides)
    if data is not None:
        ov.append(f"data.spec={data}")
    tree = apply_overrides(tree, ov)
    base_cfg = config_from_dict(tree, source if base is None else f"{source} (base {base})")

    name = raw.get("name", Path(source).stem)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        _fail(source, f"name = {name!r}: expected a folder name (letters, digits, '_', '-', '.')")

    num_points, seed = raw.get("num_points"), raw.get("seed", 0)
    if method == "random":
        if not (isinstance(num_points, int) and not isinstance(num_points, bool) and num_points >= 1):
            _fail(source, f"num_points = {num_points!r}: method: random needs a positive integer num_points")
        if not (isinstance(seed, int) and not isinstance(seed, bool)):
            _fail(source, f"seed = {seed!r}: expected an integer")
    else:
        for k in ("num_points", "seed"):
            if k in raw:
                _fail(source, f"{k}: only method: random takes '{k}' (a grid's points are its product)")

    params: list = []
    for key, spec in raw["params"].items():
        p = _parse_param(key, spec, method, base_cfg, source)
        clash = [q for q in params if q.path == p.path and (q.index is None or p.index is None or q.index == p.index)]
        if clash:
            _fail(source, f"params: '{key}' and '{clash[0].key}' set the same value")
        params.append(p)

    seeds = raw.get("seeds")
    if seeds is not None:
        if not (isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool)
                                                          and s >= 0 for s in seeds)):
            _fail(source, f"seeds = {seeds!r}: expected a non-empty list of non-negative integers")
        if len(set(seeds)) != len(seeds):
            _fail(source, f"seeds = {seeds!r}: repeated seed")
        if base_cfg.data.spec != "sim":
            _fail(source, f"seeds: only the simulator has dataset seeds, but data.spec is "
                          f"'{base_cfg.data.spec}'")
        if any(p.path == SEED_KEY for p in params):
            _fail(source, f"seeds: sweep either '{SEED_KEY}' in params or seeds:, not both")
        seeds = tuple(seeds)

    ppc = raw.get("points_per_chunk")
    if ppc is not None and not (isinstance(ppc, int) and not isinstance(ppc, bool) and ppc >= 1):
        _fail(source, f"points_per_chunk = {ppc!r}: expected a positive integer")
    description = raw.get("description", "")
    if not isinstance(description, str):
        _fail(source, "description: expected a string")
    training = any(p.training for p in params)
    return SweepSpec(name=name, source=source, text=text, base_cfg=base_cfg, method=method, params=tuple(params),
                     metrics=_parse_metrics(raw.get("metrics"), source, training), num_points=num_points,
                     seed=seed, seeds=seeds, points_per_chunk=ppc, description=description)


# --------------------------------------------------------------------------- expansion


def _plain(v):
    """YAML/NumPy value -> plain Python (tuples as lists, as the config loader takes them)."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v


def sample(spec: SweepSpec) -> list[dict]:
    """The points' swept values (key -> value), in point order, before validation.

    grid: the cartesian product in params order (last key fastest); random: ``num_points``
    draws from ``numpy.random.default_rng(seed)``, params in order within a draw. Seeds
    (``sim.seed``) vary fastest.
    """
    if spec.method == "grid":
        combos = [dict(zip([p.key for p in spec.params], map(_plain, c)))
                  for c in itertools.product(*[p.values for p in spec.params])]
    else:
        rng = np.random.default_rng(spec.seed)
        combos = []
        for _ in range(spec.num_points):
            row = {}
            for p in spec.params:
                form, args = p.dist
                if form == "uniform":
                    v = float(rng.uniform(args[0], args[1]))
                elif form == "loguniform":
                    v = float(np.exp(rng.uniform(math.log(args[0]), math.log(args[1]))))
                elif form == "int":
                    v = int(rng.integers(args[0], args[1] + 1))
                else:  # choice
                    v = _plain(args[int(rng.integers(len(args)))])
                row[p.key] = v
            combos.append(row)
    if spec.seeds is not None:
        combos = [dict(c, **{SEED_KEY: s}) for c in combos for s in spec.seeds]
    return combos


def apply_values(base_cfg, params: Sequence[Param], values: dict, source: str = "sweep"):
    """``base_cfg`` with the swept values applied (element keys compose), validated once.

    A value the config rejects raises ConfigError naming the key (``noise.range_std_m = -1:
    must be > 0``).
    """
    tree = config_to_dict(base_cfg)
    flat = flat_keys(base_cfg)
    by_path: dict = {}
    for p in params:
        by_path.setdefault(p.path, []).append(p)
    if SEED_KEY in values and not any(p.key == SEED_KEY for p in params):
        by_path.setdefault(SEED_KEY, []).append(Param(SEED_KEY, SEED_KEY, None))
    for path, ps in by_path.items():
        if ps[0].index is None:
            value = _plain(values[ps[0].key])
        else:
            value = list(flat[path])
            for p in ps:
                value[p.index] = _plain(values[p.key])
        node = tree
        *parents, leaf = path.split(".")
        for part in parents:
            node = node[part]
        node[leaf] = value
    return config_from_dict(tree, source, schema=type(base_cfg))


def format_value(v) -> str:
    """CSV cell of a swept value or metric: floats round-trip (repr), lists 'a;b', None ''."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return ";".join(format_value(x) for x in v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    if isinstance(v, np.generic):
        return format_value(v.item())
    return str(v)


def group_label(spec: SweepSpec, values: dict) -> str:
    """The structural part of a point: the swept keys that are not numeric filter parameters
    (``""`` if there are none: the whole sweep is one batched group)."""
    parts = [f"{k}={'null' if v is None else format_value(v)}" for k, v in values.items()
             if not (k != SEED_KEY and is_numeric_key(_path_of(spec, k)))]
    return ",".join(parts)


def _path_of(spec: SweepSpec, key: str) -> str:
    for p in spec.params:
        if p.key == key:
            return p.path
    return key


def expand(spec: SweepSpec) -> list[Point]:
    """Every point, validated (a ConfigError names the point, the key and the value)."""
    points = []
    for i, values in enumerate(sample(spec)):
        try:
            cfg = apply_values(spec.base_cfg, spec.params, values, source="")
        except ConfigError as exc:
            shown = ", ".join(f"{k}={format_value(v)}" for k, v in values.items())
            raise ConfigError(f"{spec.source}: point {i} ({shown}) is not a valid config: {exc}") from None
        points.append(Point(i, values, cfg, group_label(spec, values), training=spec.training))
    if not points:
        raise ConfigError(f"{spec.source}: the sweep has no points")
    return points


def group_points(points: Sequence[Point]) -> dict:
    """group label -> points (in order of first appearance)."""
    groups: dict = {}
    for p in points:
        groups.setdefault(p.group, []).append(p)
    return groups


# --------------------------------------------------------------------------- results table


def read_points_csv(path) -> tuple[list, list]:
    """(columns, rows as dicts of strings); ([], []) if the file does not exist."""
    path = Path(path)
    if not path.exists():
        return [], []
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        return list(reader.fieldnames or []), [dict(r) for r in reader]


def columns_for(spec: SweepSpec, rows: Sequence[dict]) -> list:
    """Column order: point, group, status, config_hash, swept keys, ranked metrics, the rest sorted."""
    keys = spec.keys
    ranked = [m.name for m in spec.metrics]
    fixed = set(LEAD_COLUMNS) | set(keys) | set(ranked)
    rest = sorted({k for r in rows for k in r if k not in fixed})
    present = {k for r in rows for k in r}
    return list(LEAD_COLUMNS) + keys + [m for m in ranked if m in present or not rows] + rest


def write_points_csv(path, spec: SweepSpec, rows: Sequence[dict]) -> None:
    """Atomically (re)write points.csv, rows sorted by point index."""
    rows = sorted(rows, key=lambda r: int(r["point"]))
    cols = columns_for(spec, rows)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n", extrasaction="raise")
    w.writeheader()
    for r in rows:
        w.writerow({c: r.get(c, "") for c in cols})
    write_text(path, buf.getvalue())


def summary_row(point: Point, summary: Optional[dict], status: str = "ok") -> dict:
    """points.csv row (all strings) of an evaluated point."""
    row = {"point": str(point.index), "group": point.group, "status": status,
           "config_hash": config_hash(point.cfg)}
    for k, v in point.values.items():
        row[k] = format_value(v)
    for k, v in (summary or {}).items():
        if isinstance(v, (dict, list)) and not (isinstance(v, list) and all(_is_number(x) for x in v)):
            continue  # nested training output (history, learned values): not a table cell
        row[k] = format_value(v)
    return row


def _float(cell) -> Optional[float]:
    """A metric cell as a number (true/false as 1/0); None if empty or not a number."""
    if cell is None or cell == "":
        return None
    if cell in ("true", "false"):
        return float(cell == "true")
    try:
        x = float(cell)
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def _defined(metric: str, row: dict) -> bool:
    """False where ``row``'s value of ``metric`` comes from a degenerate landmark match (an aligned
    landmark metric of too few matched landmarks, :func:`dslam.metrics.aligned_match_ok`), also in a
    points.csv written before that rule: such a value is undefined and never ranked."""
    from dslam.metrics import aligned_match_ok
    if "landmark_aligned" not in metric:
        return True
    prefix = metric[:metric.index("landmark_aligned")]          # "" or "reference_"
    cells = [_float(row.get(prefix + k)) for k in ("landmarks_matched", "landmarks_true", "landmarks_estimated")]
    if any(c is None for c in cells):
        return True                                             # counts not recorded: the metric decided
    return aligned_match_ok(*(int(c) for c in cells))


def best_points(spec: SweepSpec, rows: Sequence[dict]) -> dict:
    """best.json content: per ranked metric the best point (rows with no value skipped);
    with several seeds also the best parameter combination by the mean over seeds."""
    out: dict = {"sweep": spec.name, "points": len(rows), "metrics": {}}
    keys = spec.keys
    for m in spec.metrics:
        ok_rows = [r for r in rows if r.get("status", "ok") == "ok"]
        scored = [(v, r) for r in ok_rows if (v := _float(r.get(m.name))) is not None and _defined(m.name, r)]
        entry: dict = {"direction": "max" if m.maximize else "min", "evaluated": len(scored)}
        if len(scored) < len(ok_rows):
            entry["undefined"] = len(ok_rows) - len(scored)   # ok points without a value of this metric
        not_ok = len(rows) - len(ok_rows)
        if not_ok:
            entry["not_ok"] = not_ok                           # nonfinite / diverged points, never ranked
        if scored:
            sign = -1.0 if m.maximize else 1.0
            v, r = min(scored, key=lambda t: (sign * t[0], int(t[1]["point"])))  # ties: lowest point index
            entry.update(value=v, point=int(r["point"]), group=r["group"], config_hash=r.get("config_hash"),
                         values={k: _cell_value(r.get(k, "")) for k in keys})
        else:
            entry.update(value=None, point=None, note="no point produced this metric")
        if spec.seeds is not None and len(spec.seeds) > 1:
            combos: dict = {}          # combination -> {seed: value} (a combination drawn twice: one value a seed)
            for v, r in scored:
                combos.setdefault(tuple(r.get(k, "") for k in keys if k != SEED_KEY), {})[r.get(SEED_KEY, "")] = v
            want = {format_value(sd) for sd in spec.seeds}
            full = {c: float(np.mean(list(vs.values()))) for c, vs in combos.items() if set(vs) == want}
            if full:
                pick = (max if m.maximize else min)(full, key=full.get)
                entry["mean_over_seeds"] = {"value": full[pick], "seeds": list(spec.seeds),
                                            "values": {k: _cell_value(c) for k, c in
                                                       zip([k for k in keys if k != SEED_KEY], pick)}}
        out["metrics"][m.name] = entry
    return out


def _cell_value(cell: str):
    """Inverse of format_value for reports (numbers, lists, strings)."""
    if cell == "":
        return None
    if ";" in cell:
        return [_cell_value(c) for c in cell.split(";")]
    try:
        return int(cell)
    except ValueError:
        pass
    try:
        return float(cell)
    except ValueError:
        return {"true": True, "false": False}.get(cell, cell)


# --------------------------------------------------------------------------- plots


def write_plots(out_dir, spec: SweepSpec, rows: Sequence[dict], best: dict) -> list:
    """One scatter per (ranked metric, swept key): ``plots/<metric>__<key>.png``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dslam.io import save_figure
    out_dir = Path(out_dir) / "plots"
    written = []
    params = {p.key: p for p in spec.params}
    ok = [r for r in rows if r.get("status", "ok") == "ok"]
    for m in spec.metrics:
        for key in spec.keys:
            pts = [(r.get(key, ""), _float(r.get(m.name))) for r in ok]
            pts = [(x, y) for x, y in pts if y is not None]
            if not pts:
                continue
            xs_num = [_float(x) if ";" not in x else None for x, _ in pts]
            numeric = all(x is not None for x in xs_num)
            fig, ax = plt.subplots(figsize=(5.0, 3.6))
            ys = [y for _, y in pts]
            if numeric:
                xs = xs_num
                ax.scatter(xs, ys, s=14, alpha=0.6, label="points")
                ux = sorted(set(xs))
                if len(ux) < len(xs):  # repeated values (other keys vary): the mean per value
                    means = [float(np.mean([y for x, y in zip(xs, ys) if x == u])) for u in ux]
                    ax.plot(ux, means, "-", color="0.35", lw=1.2, label="mean")
                p = params.get(key)
                if p is not None and p.log and min(xs) > 0:
                    from matplotlib.ticker import FuncFormatter
                    ax.set_xscale("log")
                    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.4g}"))
                    ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
                    if len(ux) <= 8:
                        ax.set_xticks(ux)  # the swept values themselves
            else:
                cats = sorted({x for x, _ in pts}, key=lambda c: (str(type(_cell_value(c))), c))
                pos = {c: i for i, c in enumerate(cats)}
                xs = [pos[x] for x, _ in pts]
                ax.scatter(xs, ys, s=14, alpha=0.6, label="points")
                ax.set_xticks(range(len(cats)), cats, rotation=30 if len(cats) > 4 else 0)
            b = best["metrics"].get(m.name, {})
            if b.get("point") is not None:
                r = next(r for r in ok if int(r["point"]) == b["point"])
                bx = _float(r.get(key, "")) if numeric else pos[r.get(key, "")]
                if bx is not None:
                    ax.scatter([bx], [b["value"]], marker="*", s=140, color="red", zorder=3,
                               label=f"best (point {b['point']})")
            ax.legend(fontsize=8)
            ax.set_xlabel(key)
            ax.set_ylabel(m.name)
            ax.set_title(f"{spec.name}: {m.name} vs {key}", fontsize=9)
            ax.grid(alpha=0.3)
            fname = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{m.name}__{key}").strip("_") + ".png"
            save_figure(fig, out_dir / fname)
            plt.close(fig)
            written.append(out_dir / fname)
    return written


# --------------------------------------------------------------------------- progress


class Progress:
    """``[sweep] 64/256 points  25%  ETA 0:00:31`` on stderr (carriage return on a terminal)."""

    def __init__(self, total: int, done: int = 0, stream=None, enabled: bool = True):
        self.total, self.done, self.start_done = total, done, done
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.tty = getattr(self.stream, "isatty", lambda: False)()

    @staticmethod
    def _hms(seconds: float) -> str:
        s = int(round(seconds))
        return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"

    def line(self) -> str:
        pct = 100.0 * self.done / self.total if self.total else 100.0
        new = self.done - self.start_done
        if self.done >= self.total:
            eta = f"done in {self._hms(time.perf_counter() - self.t0)}"
        elif new > 0:
            rate = new / (time.perf_counter() - self.t0)
            eta = f"ETA {self._hms((self.total - self.done) / rate)}"
        else:
            eta = "ETA -:--:--"
        return f"[sweep] {self.done}/{self.total} points  {pct:3.0f}%  {eta}"

    def update(self, done: int) -> None:
        self.done = done
        if not self.enabled:
            return
        end = "\n" if (not self.tty or self.done >= self.total) else ""
        self.stream.write(("\r" if self.tty else "") + self.line() + end)
        self.stream.flush()

    def note(self, text: str) -> None:
        if self.enabled:
            self.stream.write(("\n" if self.tty and 0 < self.done < self.total else "") + text + "\n")
            self.stream.flush()


# --------------------------------------------------------------------------- running


@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the results folder, every row, the best points, counts."""

    out_dir: Path
    rows: list
    best: dict
    points: int
    evaluated: int
    skipped: int
    groups: int
    compiles: int
    chunks: int
    seconds: float
    stopped_early: bool = False
    info: dict = field(default_factory=dict)


def default_out_dir(spec: SweepSpec) -> Path:
    return Path(spec.base_cfg.output.root) / spec.name


def _train_entry():
    """The training entry point: ``train_from_config(cfg, out_dir=..., log=...) -> summary dict``.

    Falls back to ``dslam.learn.train.train`` followed by ``evaluate`` of the best
    checkpoint on the first ``train.val_data`` sequence (held out; ``data.spec`` if there
    is none) if ``train_from_config`` is not there. Raises SweepError if neither is.
    """
    import importlib
    try:
        tr = importlib.import_module("dslam.learn.train")
    except ImportError as exc:
        raise SweepError(f"this sweep varies learning keys (train.*, net.*, loss.*), so every point is a training "
                         f"run, but dslam.learn.train cannot be imported: {exc}") from exc
    if hasattr(tr, "train_from_config"):
        return tr.train_from_config
    if hasattr(tr, "train") and hasattr(tr, "evaluate"):
        def train_then_evaluate(cfg, out_dir, log=print):
            from dslam.learn import checkpoint as ckpt
            tsum = tr.train(cfg, out_dir=out_dir, log=log)
            spec = cfg.train.val_data[0] if cfg.train.val_data else cfg.data.spec
            summary = dict(tr.evaluate(cfg, Path(out_dir) / ckpt.BEST, spec=spec, out_dir=Path(out_dir) / "eval",
                                       log=log))
            summary["eval_data"] = spec
            for k in ("best_loss", "best_epoch", "epochs_done", "stopped", "seconds_per_epoch"):
                if k in tsum:
                    summary[f"train_{k}"] = tsum[k]
            return summary
        return train_then_evaluate
    raise SweepError("this sweep varies learning keys (train.*, net.*, loss.*), so every point is a training run, "
                     "but dslam.learn.train has no train_from_config(cfg, out_dir, log) entry point")


def _quiet(*_a, **_k):
    pass


def run_sweep(spec: SweepSpec, out_dir=None, points_per_chunk: Optional[int] = None,
              max_points: Optional[int] = None, progress: bool = True, log: Callable = None,
              on_chunk: Optional[Callable] = None, devices=None, plots: Optional[bool] = None,
              workers: Optional[int] = None) -> SweepResult:
    """Run (or resume) a sweep.

    Args:
        spec: from :func:`load_sweep`.
        out_dir: results folder (default ``<output.root>/<name>/``).
        points_per_chunk: points per batched call (default: the file's, else 64).
        max_points: evaluate at most this many new points, then stop (resumable).
        progress: print the progress bar on stderr.
        log: line logger (default: stderr through the progress bar).
        on_chunk: called as ``on_chunk(done_points_list)`` after each chunk is written
            (tests use it to interrupt a sweep).
        devices: devices of the batch mesh (default all).
        plots: write the plots (default ``output.plots`` of the base config).
        workers: evaluate the chunks on this many worker processes, one per CPU
            (:mod:`dslam.experiments.workers`; None or 1: in this process). Results
            are identical; points.csv is still written here after every chunk.

    Returns a :class:`SweepResult`. All points are validated before anything runs.
    """
    t_start = time.perf_counter()
    points = expand(spec)
    out = Path(out_dir) if out_dir is not None else default_out_dir(spec)
    ppc = int(points_per_chunk or spec.points_per_chunk or DEFAULT_POINTS_PER_CHUNK)
    if ppc < 1:
        raise ConfigError(f"points_per_chunk must be >= 1, got {ppc}")
    if spec.training:
        train_fn = _train_entry()  # fail before running anything
    import jax
    is_main = jax.process_index() == 0

    # resume: rows already in points.csv with the same (group, values) and config
    csv_path = out / "points.csv"
    _, old_rows = read_points_csv(csv_path)
    by_key = {(r.get("group", ""), tuple(r.get(k, "") for k in spec.keys)): r for r in old_rows}
    rows: dict = {}
    pending = []
    stale = 0
    for p in points:
        r = by_key.get((p.group, p.cells))
        if r is not None and r.get("config_hash") == config_hash(p.cfg):
            rows[p.index] = dict(r, point=str(p.index))
        else:
            stale += r is not None
            pending.append(p)
    skipped = len(rows)
    matched = {id(by_key.get((p.group, p.cells))) for p in points if p.index in rows}
    unmatched = [r for r in old_rows if id(r) not in matched]
    if unmatched and is_main:  # rows of another version of this sweep: keep them aside, never mix them in
        stamp = time.strftime('%Y%m%d-%H%M%S')
        stale_path = out / f"points.stale-{stamp}.csv"
        k = 1
        while stale_path.exists():                          # two runs within one second
            stale_path, k = out / f"points.stale-{stamp}-{k}.csv", k + 1
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(unmatched[0].keys()), lineterminator="\n", extrasaction="ignore")
        w.writeheader()
        w.writerows(unmatched)
        write_text(stale_path, buf.getvalue())
        write_points_csv(csv_path, spec, list(rows.values()))   # out of points.csv now, run or no run left
    if max_points is not None:
        pending = pending[:max(0, int(max_points))]
    n_workers = int(workers or 1)
    if n_workers < 1:
        raise SweepError(f"workers must be >= 1, got {workers}")
    if n_workers > 1 and spec.training:
        raise SweepError("--workers runs batched filter evaluations; a training sweep runs its points one "
                         "after another in this process (drop --workers)")
    if n_workers > 1 and (jax.process_count() > 1 or devices is not None):
        raise SweepError("--workers cannot be combined with jax.distributed or explicit devices: "
                         "use one or the other (docs/sweeps.md)")
    if jax.process_count() > 1:
        if spec.training:
            raise SweepError("training sweeps run in one process (every point is its own training run); "
                             "start them without jax.distributed")
        pending = _agree_on_pending(points, pending)
    stopped_early = len(pending) < len(points) - skipped

    bar = Progress(len(points), skipped, enabled=progress and is_main)
    log = log or bar.note
    if is_main:
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / "sweep.yaml", spec.text)
        dump_config(spec.base_cfg, out / "base_config.yaml")
    groups = group_points(pending)
    log(f"[sweep] {spec.name}: {len(points)} points in {len(group_points(points))} group(s); "
        f"{skipped} already in {csv_path}" + (f" ({stale} stale: config changed, re-run)" if stale else "")
        + (f"; {len(unmatched)} rows of another version of the sweep moved to {stale_path.name}"
           if unmatched and is_main else "")
        + f"; {len(pending)} to run, up to {ppc} per chunk -> {out}/")
    bar.update(skipped)

    stats = {"compiles": 0, "chunks": 0, "evaluated": 0}
    cache = _EVALUATORS

    def flush(new_rows):
        for r in new_rows:
            rows[int(r["point"])] = r
        stats["evaluated"] += len(new_rows)
        if is_main:
            write_points_csv(csv_path, spec, list(rows.values()))
        bar.update(len(rows))
        if on_chunk is not None:
            on_chunk(new_rows)

    pool = None
    try:
        for label, gpoints in groups.items():
            if spec.training:
                for p in gpoints:
                    run_dir = out / "runs" / f"p{p.index:05d}"
                    log(f"[sweep] point {p.index} "
                        f"({', '.join(f'{k}={format_value(v)}' for k, v in p.values.items())}): training -> {run_dir}/")
                    from dslam.experiments.health import DivergedError
                    try:
                        summary, status = train_fn(p.cfg, out_dir=run_dir, log=_quiet), "ok"
                    except DivergedError as exc:   # its evaluation diverged: a status, not the sweep's end
                        summary, status = {}, f"diverged: {exc}"
                    stats["chunks"] += 1
                    flush([summary_row(p, summary, status)])
                continue
            if n_workers > 1:
                if pool is None:
                    from dslam.experiments.workers import WorkerPool
                    pool = WorkerPool(n_workers)
                _run_group_on_workers(spec, label, gpoints, ppc, pool, stats, flush, log)
            else:
                _run_group(spec, label, gpoints, ppc, devices, cache, stats, flush, log)
    except BaseException as e:
        if pool is not None:
            pool.terminate()
        from dslam.experiments.workers import WorkerError
        if isinstance(e, WorkerError):
            raise SweepError(str(e)) from e
        raise
    if pool is not None:
        pool.close()

    rows_list = sorted(rows.values(), key=lambda r: int(r["point"]))
    cols = columns_for(spec, rows_list)
    rows_list = [{c: r.get(c, "") for c in cols} for r in rows_list]   # as in points.csv
    best = best_points(spec, rows_list)
    best["complete"] = len(rows_list) == len(points)
    info = {"name": spec.name, "source": spec.source, "method": spec.method, "points": len(points),
            "groups": len(group_points(points)), "keys": spec.keys,
            "numeric_keys": [p.key for p in spec.params if p.numeric],
            "structural_keys": [k for k in spec.keys if k == SEED_KEY or not is_numeric_key(_path_of(spec, k))],
            "training": spec.training, "metrics": [m.name for m in spec.metrics],
            "base_config_hash": config_hash(spec.base_cfg), "points_per_chunk": ppc,
            "devices": len(jax.devices()) if devices is None else len(list(devices)),
            "processes": jax.process_count(), "workers": n_workers, "complete": best["complete"]}
    if is_main:
        write_json(out / "best.json", best)
        write_json(out / "sweep.json", info)
        if (spec.base_cfg.output.plots if plots is None else plots) and rows_list:
            write_plots(out, spec, rows_list, best)
    seconds = time.perf_counter() - t_start
    if stopped_early:
        log(f"[sweep] stopped after {stats['evaluated']} new points (--max-points); re-run to continue")
    return SweepResult(out_dir=out, rows=rows_list, best=best, points=len(points), evaluated=stats["evaluated"],
                       skipped=skipped, groups=len(groups), compiles=stats["compiles"], chunks=stats["chunks"],
                       seconds=seconds, stopped_early=stopped_early, info=info)


def _agree_on_pending(points: Sequence[Point], pending: Sequence[Point]) -> list:
    """Multi-process: every process takes process 0's list of points still to run (its
    view of points.csv), so that all of them enter the same batched calls."""
    from jax.experimental import multihost_utils
    mask = np.zeros(len(points), dtype=np.int32)
    mask[[p.index for p in pending]] = 1
    mask = np.asarray(multihost_utils.broadcast_one_to_all(mask))
    return [p for p in points if mask[p.index]]


#: Compiled batch evaluators of this process, reused across groups and sweeps with the
#: same structure, stream shapes, batch size and devices (oldest dropped first).
_EVALUATORS: dict = {}
_MAX_EVALUATORS = 8


def group_evaluator(cfg0, n_points: int, ppc: int, devices, cache: dict, data_cache: Optional[dict] = None):
    """(BatchEvaluator, Sequence, fresh) for a structural group whose first point's config is ``cfg0``.

    Loads the data and its device stream (from ``data_cache`` when given, keyed by
    ``cfg0``'s hash) and reuses a compiled evaluator from ``cache`` when the structure, stream shapes,
    batch size and devices agree.
    """
    import jax
    import jax.numpy as jnp

    from dslam.experiments.batch import BatchEvaluator, device_stream, round_up, structure_of
    from dslam.experiments.run import enable_x64_if_needed, load_data
    from dslam.filter.build import build_model, dtype_of

    enable_x64_if_needed(cfg0)
    dtype = dtype_of(cfg0)
    dkey = config_hash(cfg0)
    data = data_cache.get(dkey) if data_cache is not None else None
    if data is None:
        seq = load_data(cfg0)
        data = seq, device_stream(seq.steps, dtype, cfg0.noise.use_stream_cov), jnp.asarray(seq.pose0, dtype)
        if data_cache is not None:
            data_cache.clear()                  # one group's data at a time
            data_cache[dkey] = data
    seq, steps, pose0 = data
    model0 = build_model(cfg0).astype(dtype)
    n_dev = len(jax.devices()) if devices is None else len(list(devices))
    bs = round_up(min(ppc, n_points), n_dev)
    shapes = jax.tree_util.tree_structure(steps), tuple((tuple(a.shape), str(a.dtype))
                                                        for a in jax.tree_util.tree_leaves(steps))
    dev_ids = tuple(d.id for d in (jax.devices() if devices is None else devices))
    key = (structure_of(model0), shapes, bs, dev_ids)
    ev = cache.get(key)
    if ev is None:
        ev = BatchEvaluator(model0, steps, pose0, bs, devices=devices)
        while len(cache) >= _MAX_EVALUATORS:
            cache.pop(next(iter(cache)))
        cache[key] = ev
        return ev, seq, True
    ev.steps, ev.pose0 = steps, pose0  # same shapes: the compiled executable is reused
    return ev, seq, False


def evaluate_chunk(ev, seq, chunk: Sequence[Point]) -> tuple[list, float, bool]:
    """Evaluate ``chunk`` (at most ``ev.batch_size`` points of one group) in one batched call.

    Returns (points.csv rows, wall seconds without compilation, whether it compiled).
    """
    from dslam.experiments.health import covariance_fault
    from dslam.experiments.run import summarize
    from dslam.filter.build import build_model, dtype_of

    dtype = dtype_of(chunk[0].cfg)
    compiled_before = ev.compile_s is not None
    t0 = time.perf_counter()
    res = ev([build_model(p.cfg).astype(dtype) for p in chunk])
    wall = time.perf_counter() - t0
    if not compiled_before:
        wall -= ev.compile_s
    per_point = wall / len(chunk)
    rows = []
    for i, p in enumerate(chunk):
        bad = res.finite(i)
        if bad is not None:
            status = f"nonfinite at step {bad} (t={float(seq.steps.t[bad]):.3f} s)"
            rows.append(summary_row(p, {"dataset": seq.name, "steps": seq.steps.num_steps}, status))
            continue
        result = res.result(i)
        fault = covariance_fault(result, seq.steps.t, dtype)
        if fault is not None:      # finite but meaningless numbers: no metric of this point is ranked
            rows.append(summary_row(p, {"dataset": seq.name, "steps": seq.steps.num_steps}, f"diverged: {fault}"))
            continue
        rows.append(summary_row(p, summarize(seq, result, per_point, ev.compile_s)))
    return rows, wall, not compiled_before


def _run_group(spec: SweepSpec, label: str, gpoints: list, ppc: int, devices, cache: dict, stats: dict,
               flush: Callable, log: Callable) -> None:
    """One structural group: load the data once, compile once, evaluate in batched chunks."""
    ev, seq, fresh = group_evaluator(gpoints[0].cfg, len(gpoints), ppc, devices, cache)
    log(f"[sweep] group {label or '(all numeric)'}: {seq.name}, {seq.steps.num_steps} steps, "
        f"{len(gpoints)} points, batch {ev.batch_size} over {ev.num_devices} device(s)"
        + ("" if fresh else " (compiled executable reused)"))
    for start in range(0, len(gpoints), ev.batch_size):
        new_rows, _, compiled = evaluate_chunk(ev, seq, gpoints[start:start + ev.batch_size])
        stats["compiles"] += compiled
        stats["chunks"] += 1
        flush(new_rows)


def _run_group_on_workers(spec: SweepSpec, label: str, gpoints: list, ppc: int, pool, stats: dict,
                          flush: Callable, log: Callable) -> None:
    """One structural group, its chunks handed to the worker processes as they become free."""
    bs = min(ppc, len(gpoints))
    chunks = [gpoints[s:s + bs] for s in range(0, len(gpoints), bs)]
    log(f"[sweep] group {label or '(all numeric)'}: {len(gpoints)} points, {len(chunks)} chunk(s) of up to {bs} "
        f"on {pool.size} worker process(es) (CPUs {', '.join(map(str, pool.cpus))})")
    cfg0 = gpoints[0].cfg                   # the same for every chunk: each worker loads the data once
    for rows, _, compiled in pool.map(evaluate_chunk_task, [(cfg0, len(gpoints), ppc, c) for c in chunks]):
        stats["compiles"] += compiled
        stats["chunks"] += 1
        flush(rows)


#: Per-process caches of a worker (evaluators, the current group's data).
_WORKER_DATA: dict = {}


def evaluate_chunk_task(cfg0, n_points: int, ppc: int, chunk: Sequence[Point]) -> tuple[list, float, bool]:
    """A worker process's task: :func:`evaluate_chunk` with this process's cached evaluator and data."""
    ev, seq, _ = group_evaluator(cfg0, n_points, ppc, None, _EVALUATORS, _WORKER_DATA)
    return evaluate_chunk(ev, seq, chunk)
