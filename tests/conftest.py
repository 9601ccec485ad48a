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
#: compilation cache (fast tier from a fresh clone: 7 min 56 s, then 5 min 18 s, on 2 cores). The whole
#: suite runs them.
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


def pytest_collection_modifyitems(config, items):
    seen: dict[str, set[str]] = {}
    for item in items:
        name, _, case = item.name.partition("[")
        case = case.rstrip("]")
        seen.setdefault(name, set()).add(case)
        if case in SLOW_CASES.get(name, ()):
            item.add_marker(pytest.mark.slow)
    for name, cases in SLOW_CASES.items():
        # a renamed case must not drop silently into the fast tier or out of the table
        if name in seen and not cases <= seen[name]:
            raise pytest.UsageError(
                f"tests/conftest.py SLOW_CASES[{name!r}]: no such case {sorted(cases - seen[name])}"
            )
