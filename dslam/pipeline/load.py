"""The dataset a config names, checked against it (``dslam run``, ``dslam train``, sweeps)."""

from __future__ import annotations

import dataclasses
import re
from typing import Optional

import numpy as np

from dslam.data.registry import check_dataset_only, load_sequence, truncate_sequence
from dslam.data.sim import simulate
from dslam.data.stream import DataError, Sequence, gate_ranges, set_max_obs, validate_steps


def load_data(cfg, spec: Optional[str] = None, seed: Optional[int] = None) -> Sequence:
    """The dataset named by ``spec`` (default ``cfg.data.spec``), checked against the config.

    ``data.max_time_s`` cuts every dataset, the simulator's included. A real dataset's
    observations outside ``[sensor.range_min_m, sensor.range_max_m]`` are dropped (the
    simulator's sensor span is ``sim.range_min_m`` / ``sim.range_max_m``; the number dropped
    here is ``seq.meta["range_gate_dropped"]``, always 0 for the car park, whose beacon
    extraction already keeps only that span). ``filter.max_obs`` sets the observation slots
    per step (:func:`~dslam.data.stream.set_max_obs`)."""
    spec = spec or cfg.data.spec
    m = re.fullmatch(r"sim(?::(\d+))?", spec)
    if m:  # "sim" or "sim:SEED" (another simulator seed)
        check_dataset_only(spec, cfg.data)  # (load_sequence checks the other datasets)
        seq = simulate(cfg, seed=seed if m.group(1) is None else int(m.group(1)))
        seq.name = spec
        if cfg.data.max_time_s is not None:
            seq = truncate_sequence(seq, cfg.data.max_time_s)
    else:
        seq = load_sequence(spec, cfg.data, sensor_cfg=cfg.sensor)
        steps, n = gate_ranges(seq.steps, cfg.sensor.range_min_m, cfg.sensor.range_max_m)
        seq = dataclasses.replace(seq, steps=steps, meta=dict(seq.meta, range_gate_dropped=n))
    if cfg.filter.max_obs is not None:
        seq = dataclasses.replace(seq, steps=set_max_obs(seq.steps, cfg.filter.max_obs, where=f"dataset '{spec}'"))
    if seq.control != cfg.motion.model:
        raise DataError(
            f"dataset '{spec}' provides '{seq.control}' controls but motion.model is "
            f"'{cfg.motion.model}': set --set motion.model={seq.control} (or use a config for this dataset)"
        )
    validate_steps(seq.steps, where=f"dataset '{spec}'")
    if cfg.assoc.mode == "known":  # known association needs every observation's landmark id
        zm = np.asarray(seq.steps.z_mask, bool)
        missing = int((np.asarray(seq.steps.z_id)[zm] < 0).sum())
        if missing:
            raise DataError(
                f"dataset '{spec}': assoc.mode is 'known' but {missing} of {int(zm.sum())} observations "
                f"carry no landmark id (this dataset gives no association): set --set assoc.mode=nn "
                f"or --set assoc.mode=jcbb"
            )
    return seq
