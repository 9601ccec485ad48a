"""A sweep's points: the grid or the random sample of its parameters, each a validated config,
grouped by the structure they share (one compile per group)."""

from __future__ import annotations

import itertools
import math
from typing import Sequence

import numpy as np

from dslam.config import ConfigError, config_from_dict, config_to_dict, flat_keys
from dslam.experiments.batch import is_numeric_key
from dslam.experiments.sweep.spec import SEED_KEY, Param, Point, SweepSpec, format_value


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
        combos = [
            dict(zip([p.key for p in spec.params], map(_plain, c)))
            for c in itertools.product(*[p.values for p in spec.params])
        ]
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


def group_label(spec: SweepSpec, values: dict) -> str:
    """The structural part of a point: the swept keys that are not numeric filter parameters
    (``""`` if there are none: the whole sweep is one batched group)."""
    parts = [
        f"{k}={'null' if v is None else format_value(v)}"
        for k, v in values.items()
        if not (k != SEED_KEY and is_numeric_key(_path_of(spec, k)))
    ]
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
