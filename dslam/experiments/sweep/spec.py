"""The sweep file: parsed and validated into a :class:`SweepSpec` (see :mod:`dslam.experiments.sweep`
for the format); the constants the other sweep modules share."""

from __future__ import annotations

import difflib
import math
import numbers
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from dslam.config import ConfigError, apply_overrides, config_from_dict, flat_keys, load_yaml_tree, parse_yaml_value
from dslam.config.loader import read_config_text
from dslam.experiments.batch import is_numeric_key


TOP_KEYS = (
    "name",
    "base",
    "set",
    "data",
    "method",
    "num_points",
    "seed",
    "seeds",
    "points_per_chunk",
    "metrics",
    "params",
    "description",
)


METHODS = ("grid", "random")


GRID_FORMS = ("values", "linspace", "logspace")


RANDOM_FORMS = ("uniform", "loguniform", "int", "choice")


DEFAULT_METRICS = ("landmark_rmse_m", "ate_rmse_m")


DEFAULT_POINTS_PER_CHUNK = 64


TRAIN_PREFIXES = ("train.", "net.", "loss.")


SEED_KEY = "sim.seed"


#: Summary keys of :func:`dslam.experiments.run.summarize` (plus ``reference_*`` variants).
SUMMARY_KEYS = (
    "dataset",
    "steps",
    "ate_rmse_m",
    "ate_max_m",
    "ate_aligned_rmse_m",
    "ate_aligned_max_m",
    "ate_heading_rmse_deg",
    "ate_last30_rmse_m",
    "ate_last30_aligned_rmse_m",
    "ate_n",
    "landmark_rmse_m",
    "landmark_mean_m",
    "landmark_max_m",
    "landmark_aligned_rmse_m",
    "landmarks_true",
    "landmarks_matched",
    "landmarks_missed",
    "landmarks_spurious",
    "landmarks_estimated",
    "nees_mean",
    "nees_lo",
    "nees_hi",
    "nees_inside",
    "nees_dof",
    "nees_last30_mean",
    "nees_last30_inside",
    "nis_mean",
    "nis_lo",
    "nis_hi",
    "obs_update",
    "obs_new",
    "obs_ambiguous",
    "obs_dropped",
    "obs_rejected",
    "obs_deferred",
    "obs_iterated",
    "runtime_s",
    "compile_s",
    "steps_per_s",
    # the inputs' face value (dslam.pipeline.health.input_checks); data_report / warnings are no table cells
    "observations",
    "truth_steps_fraction",
    "truth_span_fraction",
    "truth_max_gap_s",
    "truth_spread_m",
    "data_report",
    "warnings",
    "recoveries",  # divergence recoveries (None when recover.enable is off)
)


#: Metrics ranked by their maximum (everything else: minimum).
MAXIMIZE = frozenset(
    {
        "landmarks_matched",
        "reference_landmarks_matched",
        "nees_inside",
        "nees_last30_inside",
        "steps_per_s",
        "landmarks_estimated",
    }
)


#: Timing columns: they differ between runs (excluded when comparing results).
TIMING_KEYS = ("runtime_s", "compile_s", "steps_per_s")


#: Fixed leading columns of points.csv (then the swept keys, then the metrics).
LEAD_COLUMNS = ("point", "group", "status", "config_hash")


_INDEXED = re.compile(r"^(?P<path>[A-Za-z_][A-Za-z0-9_.]*)\[(?P<index>-?\d+)\]$")


class SweepError(RuntimeError):
    """A sweep that cannot run (missing training entry point, inconsistent results folder)."""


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
            _fail(
                source,
                f"params: '{path}' is a section; sweep its keys (e.g. '{next(k for k in flat if k.startswith(path + '.'))}')",
            )
        _fail(source, f"params: unknown config key '{path}'{_suggest(path, list(flat))}")
    if path == "name" or path.startswith("output."):
        _fail(source, f"params: '{path}' does not change results and cannot be swept")
    if index is not None:
        cur = flat[path]
        if not isinstance(cur, tuple):
            _fail(source, f"params: '{key}': '{path}' is not a list-valued key, so it has no elements")
        if not -len(cur) <= index < len(cur):
            _fail(
                source,
                f"params: '{key}': index {index} out of range ('{path}' has {len(cur)} elements in the base config)",
            )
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
            _fail(
                source,
                f"{where}: a distribution is a mapping with one key "
                f"({', '.join(GRID_FORMS if method == 'grid' else RANDOM_FORMS)}), got {len(spec)} keys",
            )
        form, args = next(iter(spec.items()))
        form = str(form)
        allowed = GRID_FORMS if method == "grid" else RANDOM_FORMS
        if form not in allowed:
            other = RANDOM_FORMS if method == "grid" else GRID_FORMS
            hint = (
                f" ('{form}' is for method: {'random' if method == 'grid' else 'grid'})"
                if form in other
                else _suggest(form, allowed)
            )
            _fail(source, f"{where}: unknown distribution '{form}' for method: {method}{hint}")
        if form in ("values", "choice"):
            if not isinstance(args, list) or not args:
                _fail(source, f"{where}: {form} needs a non-empty list of values")
            vals = tuple(args)
            return (
                Param(key, path, index, values=vals, log=_log_spaced(vals))
                if form == "values"
                else Param(key, path, index, dist=("choice", vals), log=_log_spaced(vals))
            )
        if form in ("linspace", "logspace"):
            if not (
                isinstance(args, list)
                and len(args) == 3
                and all(_is_number(a) for a in args)
                and float(args[2]).is_integer()
                and args[2] >= 1
            ):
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
    forms = (
        "a list of values or {linspace|logspace: [lo, hi, n]}"
        if method == "grid"
        else "{uniform|loguniform|int: [lo, hi]}, {choice: [...]} or a list of values"
    )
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
    text = read_config_text(path, source, "sweep file")  # not found / a folder / binary / not UTF-8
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
    try:  # a bad entry is the file's, not a --set option's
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
        if not (
            isinstance(seeds, list)
            and seeds
            and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)
        ):
            _fail(source, f"seeds = {seeds!r}: expected a non-empty list of non-negative integers")
        if len(set(seeds)) != len(seeds):
            _fail(source, f"seeds = {seeds!r}: repeated seed")
        if base_cfg.data.spec != "sim":
            _fail(source, f"seeds: only the simulator has dataset seeds, but data.spec is '{base_cfg.data.spec}'")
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
    return SweepSpec(
        name=name,
        source=source,
        text=text,
        base_cfg=base_cfg,
        method=method,
        params=tuple(params),
        metrics=_parse_metrics(raw.get("metrics"), source, training),
        num_points=num_points,
        seed=seed,
        seeds=seeds,
        points_per_chunk=ppc,
        description=description,
    )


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
