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
    spec = importlib.util.spec_from_file_location(f"script_{name}", path)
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
