"""Spec dispatch, truncation and data-root resolution."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dslam.config.schema import DataConfig
from dslam.data import paths
from dslam.data.registry import KNOWN_SPECS, load_sequence, truncate_sequence
from dslam.data.stream import DataError, GroundTruth, Sequence, merge_events, validate_steps


def toy_sequence(t_first=None):
    odom_t = np.arange(0.0, 10.0, 0.5)
    steps, info = merge_events(
        odom_t,
        np.ones((odom_t.size, 2)),
        np.array([1.0, 7.0]),
        [np.array([[5.0, 0.1]]), np.array([[6.0, 0.2]])],
        t0=0.0,
    )
    T = steps.num_steps
    truth = GroundTruth(
        pose=np.arange(3 * T, dtype=float).reshape(T, 3),
        pose_mask=np.ones(T, bool),
        heading_mask=np.ones(T, bool),
        landmarks=np.zeros((1, 2)),
        landmark_ids=np.zeros(1, int),
    )
    meta = {} if t_first is None else {"t_first": t_first}
    return Sequence(
        name="toy", steps=steps, pose0=np.zeros(3), control="unicycle", truth=truth, report={"frames": 2}, meta=meta
    )


def test_data_root_env(monkeypatch, tmp_path):
    monkeypatch.delenv(paths.ENV_VAR, raising=False)
    assert paths.data_root() == Path("data")
    monkeypatch.setenv(paths.ENV_VAR, "")
    assert paths.data_root() == Path("data")
    monkeypatch.setenv(paths.ENV_VAR, str(tmp_path))
    assert paths.data_root() == tmp_path
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "f.txt").write_text("x")
    assert paths.require_file("ds", "f.txt") == tmp_path / "ds" / "f.txt"
    with pytest.raises(DataError, match=r"ds: file 'g.txt' not found: expected .*ds/g.txt.*Set DSLAM_DATA"):
        paths.require_file("ds", "g.txt")
    with pytest.raises(DataError, match=r"no folder 'other' under the data root"):
        paths.require_file("other", "g.txt")
    monkeypatch.setenv(paths.ENV_VAR, str(tmp_path / "nowhere"))
    with pytest.raises(DataError, match=r"the data root .*nowhere does not exist"):
        paths.require_file("ds", "f.txt")


def test_known_specs_documented():
    assert {
        "sim",
        "carpark",
        "victoria_park/full",
        "victoria_park/noassoc",
        "victoria_park/aa3",
        "utias/MRCLAM_DatasetK/RobotN",
    } == set(KNOWN_SPECS)


@pytest.mark.parametrize(
    "spec",
    [
        "nope",
        "carpark2",
        "victoria_park",
        "victoria_park/other",
        "utias",
        "utias/MRCLAM_Dataset1",
        "utias/MRCLAM_Dataset1/RobotA",
    ],
)
def test_unknown_or_malformed_spec(spec):
    with pytest.raises(DataError, match="utias/MRCLAM_Dataset"):
        load_sequence(spec, DataConfig())


def test_unknown_spec_lists_forms():
    with pytest.raises(DataError) as e:
        load_sequence("bogus")
    for k in KNOWN_SPECS:
        assert repr(k) in str(e.value)


def test_sim_spec():
    with pytest.raises(DataError, match="simulator"):
        load_sequence("sim", DataConfig())
    seq = load_sequence("sim", DataConfig(max_time_s=3.0), sim_fn=lambda: toy_sequence())
    assert seq.steps.t[-1] <= 3.0 and seq.report["steps_truncated"] > 0


def test_missing_data_via_registry(tmp_data_root):
    for spec in ("carpark", "victoria_park/full", "victoria_park/aa3", "utias/MRCLAM_Dataset1/Robot1"):
        with pytest.raises(DataError, match="DSLAM_DATA"):
            load_sequence(spec, DataConfig(spec=spec))


def test_truncate_sequence():
    seq = toy_sequence()
    assert truncate_sequence(seq, None) is seq
    assert truncate_sequence(seq, 100.0) is seq
    cut = truncate_sequence(seq, 4.0)
    validate_steps(cut.steps)
    assert cut.steps.t[-1] == 4.0 and cut.steps.num_steps == 8
    assert cut.truth.pose.shape == (8, 3) and cut.report["steps_truncated"] == seq.steps.num_steps - 8
    assert cut.report["frames"] == 2 and seq.report.get("steps_truncated") is None
    late = truncate_sequence(toy_sequence(t_first=-2.0), 4.0)  # counted from the log's first event
    assert late.steps.t[-1] == 2.0
    with pytest.raises(DataError, match="keeps no step"):
        truncate_sequence(seq, 0.1)


# --------------------------------------------------------------------------- real data


def test_real_dispatch_carpark(carpark_root):
    seq = load_sequence(
        "carpark",
        DataConfig(spec="carpark", max_time_s=10.0, initial_heading_deg=-112.0, pole_radius_m=0.1, min_intensity=1),
    )
    assert seq.name == "carpark" and seq.control == "ackermann"
    assert np.isclose(seq.pose0[2], np.deg2rad(-112.0)) and seq.meta["extraction"]["pole_radius"] == 0.1
    assert seq.steps.t[-1] - seq.meta["t_first"] <= 10.0
    none = load_sequence("carpark", DataConfig(max_time_s=10.0, min_intensity=40000))
    assert none.report["detections"] == 0


def test_real_dispatch_victoria(victoria_root):
    for spec, control in (
        ("victoria_park/full", "se2"),
        ("victoria_park/noassoc", "se2"),
        ("victoria_park/aa3", "ackermann"),
    ):
        seq = load_sequence(spec, DataConfig(spec=spec, max_time_s=50.0))
        assert seq.name == spec and seq.control == control
        validate_steps(seq.steps)


def test_real_dispatch_utias(utias_root):
    seq = load_sequence("utias/MRCLAM_Dataset1/Robot2", DataConfig(max_time_s=60.0))
    assert seq.name == "utias/MRCLAM_Dataset1/Robot2" and seq.control == "unicycle"
    assert np.isclose(seq.steps.t[-1], 60.0)
    with pytest.raises(DataError, match=r"robots present in .*Robot1.*Robot5"):
        load_sequence("utias/MRCLAM_Dataset1/Robot9", DataConfig())


def test_load_data_applies_max_time_to_the_simulator_and_filter_max_obs():
    """dslam run / train / eval load through load_data: data.max_time_s cuts the simulator too
    (it used to run the whole sim.duration_s), and filter.max_obs sets the observation slots."""
    from dslam.config import load_config
    from dslam.experiments.run import load_data

    cfg = load_config("configs/sim.yaml", ["sim.duration_s=20"])
    whole = load_data(cfg)
    cut = load_data(load_config("configs/sim.yaml", ["sim.duration_s=20", "data.max_time_s=5"]))
    assert whole.steps.t[-1] > 15.0 and cut.steps.t[-1] <= 5.0 + 1e-9
    assert cut.steps.num_steps == int((whole.steps.t <= cut.steps.t[-1]).sum())
    wide = load_data(load_config("configs/sim.yaml", ["sim.duration_s=20", "filter.max_obs=40"]))
    assert wide.steps.z.shape[1] == 40 and wide.steps.z_mask.sum() == whole.steps.z_mask.sum()
    with pytest.raises(DataError, match=r"dataset 'sim': step \d+ .* more than filter\.max_obs=1"):
        load_data(load_config("configs/sim.yaml", ["sim.duration_s=20", "filter.max_obs=1"]))


def test_load_data_gates_a_real_dataset_by_the_sensor_range():
    """sensor.range_min_m / range_max_m drop a real dataset's observations outside the span
    (the car park: in its beacon extraction; the others after loading)."""
    from conftest import require_dataset

    from dslam.config import load_config
    from dslam.experiments.run import load_data

    require_dataset("carpark")
    full = load_data(load_config("configs/carpark_thesis.yaml"))
    near = load_data(load_config("configs/carpark_thesis.yaml", ["sensor.range_max_m=8"]))
    r_full = full.steps.z[..., 0][full.steps.z_mask]
    r_near = near.steps.z[..., 0][near.steps.z_mask]
    assert r_near.max() <= 8.0 and r_near.size == int((r_full <= 8.0).sum()) and r_near.size < r_full.size
    require_dataset("utias")
    cfg = load_config("configs/utias.yaml", ["data.max_time_s=300"])
    u = load_data(cfg, "utias/MRCLAM_Dataset1/Robot1")
    v = load_data(
        load_config("configs/utias.yaml", ["data.max_time_s=300", "sensor.range_max_m=3"]),
        "utias/MRCLAM_Dataset1/Robot1",
    )
    r = u.steps.z[..., 0][u.steps.z_mask]
    assert u.meta["range_gate_dropped"] == 0 and v.meta["range_gate_dropped"] == int((r > 3.0).sum()) > 0
    assert v.steps.z[..., 0][v.steps.z_mask].max() <= 3.0
