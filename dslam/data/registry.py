"""Dataset specs -> :class:`~dslam.data.stream.Sequence`.

``load_sequence(spec, data_cfg)`` dispatches a real-data spec to its loader. The
simulator (spec ``"sim"``) needs the whole run configuration and lives in
``dslam.data.sim``; pass ``sim_fn`` (a no-argument callable returning the simulated
Sequence) to route it through here, else ``"sim"`` is a DataError.

``data_cfg.max_time_s`` is applied inside each loader, on the raw events, so that the
report's counts describe what was kept (the car park and aa3 count from the first
event of the log; UTIAS from t = 0; the Victoria Park g2o graphs count **poses**,
their time being the pose index). :func:`truncate_sequence` cuts an already loaded
sequence.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import numpy as np

from dslam.config.schema import DataConfig
from dslam.data.carpark import load_carpark
from dslam.data.stream import DataError, GroundTruth, Sequence
from dslam.data.utias import load_utias, parse_spec
from dslam.data.victoria_park import load_aa3, load_g2o

#: The accepted spec forms and what they load.
KNOWN_SPECS = {
    "sim": "built-in simulator (dslam.data.sim; needs the whole Config)",
    "carpark": "ACFR car park: odometry (ackermann), laser beacons, GPS + 15 surveyed beacons",
    "victoria_park/full": "Victoria Park g2o graph, se2 odometry, range-bearing with known ids",
    "victoria_park/noassoc": "Victoria Park g2o graph, se2 odometry, range-bearing without ids",
    "victoria_park/aa3": "Victoria Park raw dead reckoning (ackermann) + GPS, no observations",
    "utias/MRCLAM_DatasetK/RobotN": "UTIAS MRCLAM dataset K, robot N (unicycle, Vicon truth)",
}


def _valid_forms() -> str:
    return ", ".join(repr(k) for k in KNOWN_SPECS)


#: Reading options that only one kind of dataset has: key -> (predicate on the stripped spec, what the option
#: does, the specs it is for).
DATASET_ONLY = {
    "laser_time_offset_s": (lambda s: s == "carpark", "shifts the car park's laser time stamps", "carpark"),
    "camera_time_offset_s": (
        lambda s: s == "utias" or s.startswith("utias/"),
        "shifts a UTIAS robot's measurement time stamps",
        "utias/MRCLAM_DatasetK/RobotN",
    ),
    "odom_shift_s": (
        lambda s: s == "utias" or s.startswith("utias/"),
        "shifts a UTIAS robot's recorded commands in time",
        "utias/MRCLAM_DatasetK/RobotN",
    ),
    "odom_scale": (
        lambda s: s == "utias" or s.startswith("utias/") or s in ("victoria_park/full", "victoria_park/noassoc"),
        "scales the recorded odometry (a UTIAS robot's commands, Victoria Park's g2o increments)",
        "utias/MRCLAM_DatasetK/RobotN, victoria_park/full, victoria_park/noassoc",
    ),
}


def check_dataset_only(spec: str, data_cfg: DataConfig) -> None:
    """DataError if a reading option of one dataset that changes the data (:data:`DATASET_ONLY`:
    ``data.laser_time_offset_s`` for the car park, ``data.camera_time_offset_s`` for UTIAS) is set
    for another dataset (the simulator included)."""
    s = spec.strip().rstrip("/")
    for key, (applies, what, where) in DATASET_ONLY.items():
        value, default = getattr(data_cfg, key), DataConfig.__dataclass_fields__[key].default
        if value != default and not applies(s):
            raise DataError(
                f"data.{key} = {value} {what} (datasets {where}); dataset {spec!r} has none to "
                f"change: set it to {default} (or drop it) for this dataset"
            )


def load_sequence(
    spec: str, data_cfg: Optional[DataConfig] = None, sim_fn: Optional[Callable[[], Sequence]] = None, sensor_cfg=None
) -> Sequence:
    """Load the dataset named by ``spec`` (``spec`` wins over ``data_cfg.spec``).

    Args:
        spec: one of :data:`KNOWN_SPECS` (relative to the data root ``$DSLAM_DATA``).
        data_cfg: cut and extraction options (``max_time_s``; car park:
            ``initial_heading_deg``, ``heading_from_gps_s``, ``heading_method``, ``pole_radius_m``,
            ``min_intensity``, ``laser_time_offset_s``; UTIAS: ``drop_repeats_s``,
            ``camera_time_offset_s``, ``odom_scale``, ``odom_shift_s``; Victoria Park g2o:
            ``odom_scale``; an option set for a dataset it does not apply to is a DataError). Default: ``DataConfig()``.
        sim_fn: optional callable producing the simulated sequence for ``"sim"``.
        sensor_cfg: optional :class:`~dslam.config.schema.SensorConfig`: the car park's beacon
            extraction keeps detections within its ``range_min_m`` .. ``range_max_m``
            (default 1 .. 30 m). Other datasets are gated by the caller
            (:func:`dslam.experiments.run.load_data`).

    Raises:
        DataError: unknown or malformed spec, missing files, bad data.
    """
    cfg = data_cfg if data_cfg is not None else DataConfig(spec=spec)
    s = spec.strip().rstrip("/")
    check_dataset_only(spec, cfg)
    if s == "sim":
        if sim_fn is None:
            raise DataError(
                "spec 'sim' is the built-in simulator: build it with dslam.data.sim (it needs the "
                "whole Config), or pass sim_fn to load_sequence"
            )
        seq = sim_fn()
        return truncate_sequence(seq, cfg.max_time_s) if cfg.max_time_s is not None else seq
    if s == "carpark":
        return load_carpark(
            max_time_s=cfg.max_time_s,
            initial_heading_deg=cfg.initial_heading_deg,
            heading_from_gps_s=cfg.heading_from_gps_s,
            heading_method=cfg.heading_method,
            pole_radius_m=cfg.pole_radius_m,
            min_intensity=cfg.min_intensity,
            laser_time_offset_s=cfg.laser_time_offset_s,
            **(
                {} if sensor_cfg is None else {"range_min": sensor_cfg.range_min_m, "range_max": sensor_cfg.range_max_m}
            ),
        )
    if s in ("victoria_park/full", "victoria_park/noassoc"):
        return load_g2o(s.split("/")[1], max_time_s=cfg.max_time_s, odom_scale=cfg.odom_scale)
    if s == "victoria_park/aa3":
        return load_aa3(max_time_s=cfg.max_time_s)
    if s.startswith("utias/") or s == "utias":
        parse_spec(s)
        return load_utias(
            s,
            max_time_s=cfg.max_time_s,
            drop_repeats_s=cfg.drop_repeats_s,
            camera_time_offset_s=cfg.camera_time_offset_s,
            odom_scale=cfg.odom_scale,
            odom_shift_s=cfg.odom_shift_s,
        )
    raise DataError(
        f"unknown dataset spec {spec!r}; valid forms: {_valid_forms()} "
        f"(K, N integers, e.g. 'utias/MRCLAM_Dataset1/Robot3')"
    )


def truncate_sequence(seq: Sequence, max_time_s: Optional[float]) -> Sequence:
    """Keep the steps with ``t - t_start <= max_time_s`` (None: unchanged).

    ``t_start`` is ``seq.meta['t_first']`` if the loader recorded it (the first event of
    the log), else the time of the initial pose (``t[0] - dt[0]``). Truth is cut with
    the steps, and so is ``seq.reference``; the report gains ``steps_truncated``. DataError if nothing is left.
    """
    if max_time_s is None:
        return seq
    st = seq.steps
    t_start = float(seq.meta.get("t_first", st.t[0] - st.dt[0])) if st.num_steps else 0.0
    n = int(np.searchsorted(st.t, t_start + float(max_time_s), side="right"))
    if n == 0:
        raise DataError(
            f"{seq.name}: max_time_s={max_time_s} keeps no step (first step at "
            f"t={st.t[0] if st.num_steps else None}, start {t_start})"
        )
    if n == st.num_steps:
        return seq
    truth = seq.truth
    if truth is not None:
        truth = GroundTruth(
            pose=truth.pose[:n],
            pose_mask=truth.pose_mask[:n],
            heading_mask=truth.heading_mask[:n],
            landmarks=truth.landmarks,
            landmark_ids=truth.landmark_ids,
        )
    ref = seq.reference
    if ref is not None:
        ref = ref._replace(pose=ref.pose[:n], pose_mask=ref.pose_mask[:n], heading_mask=ref.heading_mask[:n])
    report = dict(seq.report)
    report["steps_truncated"] = int(report.get("steps_truncated", 0) + st.num_steps - n)
    return dataclasses.replace(seq, steps=st.slice(0, n), truth=truth, report=report, reference=ref)
