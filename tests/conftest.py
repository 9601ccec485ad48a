"""Shared test fixtures.

Real-data tests read the public datasets from the data root (``$DSLAM_DATA``, default
``data/``); they are skipped, with the reason, only when the root or the dataset's
files are absent. Synthetic bad-data tests write tiny files under ``tmp_path`` and
point ``DSLAM_DATA`` there (``tmp_data_root``).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import jax
import pytest

from dslam.data.paths import ENV_VAR, data_root as _data_root

# JAX flags, set once for the whole suite (before any test module compiles anything):
# float64 (the NumPy reference is matched at 1e-9) and a persistent compilation cache, so a
# program that many tests trace alike (the same filter on the same shapes) is compiled once,
# also across the subprocesses some tests start (they read the same variables).
# DSLAM_TEST_JAX_CACHE picks the folder; "off" disables it.
_CACHE = os.environ.get("DSLAM_TEST_JAX_CACHE") or str(Path(tempfile.gettempdir()) / f"dslam-jax-cache-{os.getuid()}")
if _CACHE != "off":
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _CACHE)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update(
        "jax_persistent_cache_min_compile_time_secs", float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"])
    )

#: Files each real dataset needs (relative to the data root).
DATASET_FILES = {
    "carpark": ["carpark/data_set.mat", "carpark/beac_juan3.mat"],
    "victoria_park": [
        "victoria_park/victoriaPark-full.g2o",
        "victoria_park/victoriaPark-noassoc.g2o",
        "victoria_park/aa3_dr.mat",
        "victoria_park/aa3_gpsx.mat",
    ],
    "victoria_park_reference": [
        "victoria_park/victoriaPark-full.g2o",
        "victoria_park/victoriaPark-noassoc.g2o",
        "victoria_park/batch_reference_poses.csv",
        "victoria_park/batch_reference_landmarks.csv",
    ],
    "utias": ["utias/MRCLAM_Dataset1/Barcodes.dat", "utias/MRCLAM_Dataset1/Landmark_Groundtruth.dat"]
    + [
        f"utias/MRCLAM_Dataset1/Robot{r}_{k}.dat"
        for r in range(1, 6)
        for k in ("Odometry", "Measurement", "Groundtruth")
    ],
}


def write_points_csv(path, rows: list) -> None:
    """A sweep's ``points.csv`` at ``path``: ``rows`` (dicts with the same keys) under a header."""
    import csv

    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def load_script(name: str):
    """The module of ``scripts/<name>.py``, ``scripts/studies/<name>.py`` or
    ``scripts/bench/<name>.py`` (scripts are not a package), freshly executed."""
    import importlib.util

    scripts = Path(__file__).resolve().parents[1] / "scripts"
    path = next(
        (d / f"{name}.py" for d in (scripts, scripts / "studies", scripts / "bench") if (d / f"{name}.py").is_file()),
        scripts / f"{name}.py",
    )
    spec = importlib.util.spec_from_file_location("script_" + name.replace("/", "_"), path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def require_dataset(name: str) -> Path:
    """The data root, absolute, if every file of dataset ``name`` is there, else ``pytest.skip``
    saying why. Absolute because CI's default root is relative (``../shared/datasets``): a
    symlink made from it in ``tmp_path`` would resolve against the link's folder."""
    root = _data_root().resolve()
    if not root.is_dir():
        pytest.skip(f"data root {root} is absent (set {ENV_VAR} to the datasets folder)")
    missing = [f for f in DATASET_FILES[name] if not (root / f).is_file()]
    if missing:
        pytest.skip(
            f"dataset '{name}' is absent from the data root {root}: missing {missing[:3]}"
            f"{' ...' if len(missing) > 3 else ''}"
        )
    return root


@pytest.fixture
def data_root() -> Path:
    """The data root, absolute (skips when it does not exist)."""
    root = _data_root().resolve()
    if not root.is_dir():
        pytest.skip(f"data root {root} is absent (set {ENV_VAR} to the datasets folder)")
    return root


@pytest.fixture
def carpark_root() -> Path:
    return require_dataset("carpark")


@pytest.fixture
def victoria_root() -> Path:
    return require_dataset("victoria_park")


@pytest.fixture
def utias_root() -> Path:
    return require_dataset("utias")


@pytest.fixture
def tmp_data_root(tmp_path, monkeypatch) -> Path:
    """An empty data root under ``tmp_path``, with ``DSLAM_DATA`` pointing at it."""
    monkeypatch.setenv(ENV_VAR, str(tmp_path))
    return tmp_path


#: Parametrised cases left out of the fast tier (``-m "not slow"``): the same code paths as the
#: case of each family that stays (named after the arrow), measured at 7-18 s each with a cold
#: compilation cache (fast tier from a fresh clone: 7 min 56 s, then 5 min 18 s, on 2 cores). They
#: are in the heavy tier too (see HEAVY).
SLOW_CASES = {
    "test_fej_matches_numpy_reference": {"known-ackermann", "nn-unicycle", "known-unicycle", "nn-se2", "known-se2"},
    # -> nn-ackermann
    "test_observation_vjp_equals_autodiff": {
        "new-iekf3",
        "first-iekf3",
        "padded-iekf3",
        "update-iekf3",
        "first-fej",
        "new-fej",
    },
    # -> every ekf case, update-fej, padded-fej (the iterated update: test_iterated_ekf_matches_numpy_reference)
    "test_observation_vmap_of_grad_matches_loop": {
        "fej",
        "ekf",
    },  # -> test_vmap_over_8_parameter_sets_equals_separate_runs
    "test_iterated_ekf_matches_numpy_reference": {"ackermann", "unicycle"},  # -> se2
    "test_adaptive_iteration_matches_numpy_reference": {"se2-True", "unicycle-True", "ackermann-False"},
    # -> test_iterated_ekf_matches_numpy_reference[se2]
    "test_deferred_initialisation_matches_numpy_reference": {"se2-jcbb-False", "se2-nn-True", "unicycle-known-True"},
    # -> ackermann-nn-True
    "test_preintegrated_equals_step_by_step": {"se2-nn-over2", "ackermann-known-over3", "unicycle-known-over1"},
    # -> ackermann-nn-over0
    "test_stream_covariances_match_numpy_reference": {"se2-known"},  # -> ackermann-nn
}


#: The heavy tier (``-m heavy``, also ``slow``), which CI's command (``-m "not heavy"``) leaves out
#: to stay under 15 minutes on 2 cores: ``{"file::test": cases}`` (``None``: every case). Each either reruns
#: a study script against its committed rows, runs a whole long log, or checks again a code path
#: that a CI test of the same family covers (named after the arrow). Measured in the stop-31
#: whole-suite run (1655 s, -n 2): these 1933 of its 3262 worker-seconds.
HEAVY = {
    # study scripts rerun against their committed reports (results/studies/<study>/)
    "tests/studies/test_sim_recovery.py::test_script_trains_each_draw_and_reports_what_it_learned": None,  # sim_recovery, 74 s
    "tests/studies/test_utias_select.py::test_utias_adapt_script_trains_without_truth_and_reports": None,  # 97 s
    "tests/studies/test_utias_latency_scan.py::test_the_scan_reproduces_its_committed_rows": None,  # 51 s
    "tests/studies/test_carpark_latency_scan.py::test_the_scan_reproduces_its_committed_rows": None,
    "tests/studies/test_utias_shift.py::test_shift_script_on_a_cut_of_robot_4": None,
    "tests/studies/test_targets.py::test_the_hand_tuned_robot5_baseline_it_reads_is_reproduced": None,
    "tests/studies/test_targets.py::test_the_learned_bias_it_reads_is_the_committed_sim_checkpoints": None,
    "tests/learn/test_thesis_ann.py::test_script_smoke": None,  # scripts/thesis_ann.py
    # whole runs: -> test_calibrate_recovers_a_gross_speed_gain_on_a_short_cut, the watchdog unit tests
    "tests/learn/test_calibrate.py::test_calibrate_check_dataset1_mixed_case": None,  # 131 s
    "tests/learn/test_watchdog.py::test_stalled_training_exits_75_and_the_supervised_run_resumes_it_exactly": None,  # 111 s
    # finite-difference checks of the filter variants -> test_loss_gradient_matches_finite_differences
    # (the plain filter, every loss) and test_grad_matches_central_differences
    "tests/learn/test_learn_losses.py::test_adaptive_iteration_loss_gradient_matches_finite_differences": None,
    "tests/learn/test_learn_losses.py::test_deferred_initialisation_loss_gradient_matches_finite_differences": None,
    "tests/learn/test_learn_losses.py::test_iterated_ekf_loss_gradient_matches_finite_differences": None,
    "tests/learn/test_learn_losses.py::test_stream_covariance_loss_gradient_matches_finite_differences": None,
    "tests/learn/test_learn_losses.py::test_fej_loss_gradient_matches_finite_differences": None,
    # training: -> test_a_validation_segment_never_reads_the_held_out_part[False],
    # test_cli_train_stop_after_and_eval, test_training_reduces_loss_and_moves_bias_and_scale
    "tests/learn/test_learn_train.py::test_windowed_validation_equals_the_windows_run_one_by_one": None,
    "tests/learn/test_learn_train.py::test_init_checkpoint_with_learned_noise_needs_learn_noise": None,
    "tests/learn/test_learn_train.py::test_minibatch_of_windows_from_two_sequences_without_carry": None,
    "tests/learn/test_learn_train.py::test_freeze_keeps_the_frozen_group_and_trains_the_rest": None,
    "tests/learn/test_learn_train.py::test_freeze_association_turns_nn_decisions_into_known_ids": None,
    "tests/learn/test_learn_train.py::test_a_validation_segment_never_reads_the_held_out_part": {"True"},
    "tests/learn/test_learn_train.py::test_eval_says_when_the_configs_noise_is_not_used": None,
    "tests/learn/test_learn_train.py::test_nn_val_rescore_is_the_runs_own_validation_loss_and_turns_freezing_off": None,
    # sweeps: -> test_batched_equals_separate_runs, test_cli_sweep_end_to_end,
    # test_ctrl_c_stops_workers_keeps_finished_chunks_and_a_rerun_completes (resume, workers)
    "tests/experiments/test_sweep_run.py::test_resume_evaluates_no_point_twice_and_gives_the_same_csv": None,
    "tests/experiments/test_sweep_run.py::test_two_processes_with_jax_distributed_match_one_process": None,
    "tests/experiments/test_sweep_run.py::test_a_jcbb_sweep_keeps_frames_whole_and_equals_separate_runs": None,
    "tests/experiments/test_sweep_run.py::test_sharded_equals_one_device_in_a_subprocess": None,
    "tests/experiments/test_sweep_run.py::test_a_finished_sweep_cut_down_moves_the_dropped_rows_out_of_points_csv": None,
    "tests/experiments/test_workers.py::test_sweep_on_two_workers_equals_in_process_and_resumes": None,
    # recovery: -> the unicycle-True reference case, ackermann-True bit-identity, kidnapped se2
    "tests/filter/test_recover.py::test_run_that_never_diverges_is_unchanged_to_the_bit": {
        "unicycle-False",
        "se2-False",
    },
    "tests/filter/test_recover.py::test_kidnapped_robot_recovers": {"unicycle"},
    "tests/filter/test_recover.py::test_recovery_matches_numpy_reference": {"se2-False", "unicycle-False"},
    "tests/filter/test_recover.py::test_batched_sweep_counts_recoveries": None,
    # filter: -> test_iterating_the_poorly_linearised_update_..., the nearest-neighbour NEES case,
    # test_inflation_matches_numpy_reference[jcbb], test_preintegrated_equals_step_by_step_with_a_lagged_correction
    "tests/filter/test_filter_iterate_when.py::test_a_large_factor_never_iterates": None,
    "tests/filter/test_consistency.py::test_pose_nees_inside_95_percent_bounds_known_association": None,
    "tests/filter/test_gate_inflation.py::test_inflation_matches_numpy_reference": {"nn"},
    "tests/filter/test_gate_inflation.py::test_inflation_changes_the_decision_and_nothing_else": None,
    "tests/filter/test_preint.py::test_gradients_of_both_paths_agree": None,
    "tests/filter/test_preint.py::test_lag_sequence_equals_the_default_scan": None,
    # second checks moved out after the first CI run of the tier measured 1550 worker-seconds (799 s):
    # -> test_training_reduces_loss_and_moves_bias_and_scale (the clip runs train twice),
    # test_grad_matches_central_differences, the float32 real-data runs, the fast tier's new-model run,
    # test_fej_matches_numpy_reference[nn-ackermann], test_jcbb_beats_nearest_neighbour_...
    "tests/learn/test_learn_train.py::test_clip_inputs_leaves_training_unchanged_and_is_part_of_the_checkpoint": None,
    "tests/filter/test_filter_grad_vmap.py::test_grad_with_chunked_checkpointing_matches_unchunked": None,
    "tests/filter/test_preint.py::test_float32_preintegrated_runs_without_nan": None,
    "tests/models/test_extending.py::test_a_gradient_flows_through_the_new_motion_model": None,
    "tests/filter/test_filter_reference.py::test_fej_state_carried_across_windows_equals_one_run": None,
    "tests/filter/test_jcbb.py::test_carpark_with_jcbb_maps_the_15_beacons": None,
    "tests/filter/test_jcbb.py::test_jcbb_float32_runs_without_nan": None,
    "tests/learn/test_learn_losses.py::test_training_step_calls_no_lapack_except_the_deferral_cholesky": None,
    # real data: -> the float32 cases of the same runs
    "tests/experiments/test_real_runs.py::test_victoria_park_full_graph_completes": {"float64"},
    "tests/experiments/test_real_runs.py::test_utias_robot_runs_with_ground_truth": {"float64"},
}
#: Committed car-park checkpoints whose float32 run is heavy (-> test_carpark_runs_in_both_precisions[float32]).
HEAVY_PREFIXES = (
    "tests/experiments/test_real_runs.py::test_committed_checkpoints_run_in_float32[configs/carpark_map.yaml",
    "tests/experiments/test_real_runs.py::test_committed_checkpoints_run_in_float32[configs/carpark_learned.yaml",
)


def _check_tables(seen: dict, files: set, prefixes: set) -> None:
    """A renamed test or case must not drop silently into a faster tier or out of a table.
    ``seen``: test -> its cases, ``files``: the collected test files."""
    for name, cases in SLOW_CASES.items():
        if name in seen and not cases <= seen[name]:
            raise pytest.UsageError(
                f"tests/conftest.py SLOW_CASES[{name!r}]: no such case {sorted(cases - seen[name])}"
            )
    root = Path(__file__).resolve().parents[1]
    for key, cases in HEAVY.items():
        if not (root / key.split("::")[0]).is_file():
            raise pytest.UsageError(f"tests/conftest.py HEAVY[{key!r}]: no such file")
        if key.split("::")[0] not in files:
            continue  # its file was not collected (a run of other files)
        if key not in seen:
            raise pytest.UsageError(f"tests/conftest.py HEAVY[{key!r}]: no such test")
        if cases is not None and not cases <= seen[key]:
            raise pytest.UsageError(f"tests/conftest.py HEAVY[{key!r}]: no such case {sorted(cases - seen[key])}")
    for p in HEAVY_PREFIXES:
        if p.split("::")[0] in files and p not in prefixes:
            raise pytest.UsageError(f"tests/conftest.py HEAVY_PREFIXES: no test starts with {p!r}")


def pytest_collection_modifyitems(config, items):
    seen: dict[str, set[str]] = {}
    files, prefixes = set(), set()
    for item in items:
        test, _, case = item.nodeid.partition("[")
        case = case[:-1] if case.endswith("]") else case
        path, _, name = test.rpartition("::")
        files.add(path)
        seen.setdefault(name, set()).add(case)
        seen.setdefault(test, set()).add(case)
        slow_case = case in SLOW_CASES.get(name, ())
        heavy = HEAVY.get(test, ())
        hit = [p for p in HEAVY_PREFIXES if item.nodeid.startswith(p)]
        prefixes.update(hit)
        if heavy is None or case in heavy or slow_case or hit:
            item.add_marker(pytest.mark.heavy)
            item.add_marker(pytest.mark.slow)
    # a run of chosen tests (file::test, --lf, --ff) collects part of a file: nothing to check
    partial = (
        any("::" in str(a) for a in config.args)
        or config.getoption("lf", False)
        or config.getoption("failedfirst", False)
    )
    if not partial:
        _check_tables(seen, files, prefixes)
