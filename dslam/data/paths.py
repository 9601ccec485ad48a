"""Where the real datasets live.

The data root is the environment variable ``DSLAM_DATA`` if set (and not empty),
else ``data/`` relative to the current working directory. Each dataset sits in
its own folder below the root (``carpark/``, ``victoria_park/``,
``utias/MRCLAM_DatasetK/``) with the publishers' file names.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dslam.data.stream import DataError

#: Environment variable naming the data root.
ENV_VAR = "DSLAM_DATA"
#: Data root used when ``DSLAM_DATA`` is not set (relative to the working directory).
DEFAULT_ROOT = "data"


def data_root() -> Path:
    """The data root: ``$DSLAM_DATA`` if set and non-empty, else ``./data``."""
    root = os.environ.get(ENV_VAR, "").strip()
    return Path(root if root else DEFAULT_ROOT)


def dataset_dir(dataset: str) -> Path:
    """``data_root() / dataset`` (not checked)."""
    return data_root() / dataset


def require_file(dataset: str, relpath: str) -> Path:
    """Path of ``relpath`` inside the dataset folder ``dataset``; DataError if absent.

    The error names the full expected path, the data root in use and how to change it.
    """
    path = dataset_dir(dataset) / relpath
    if not path.is_file():
        root = data_root()
        src = (
            f"${ENV_VAR}={os.environ[ENV_VAR]!r}"
            if os.environ.get(ENV_VAR, "").strip()
            else f"default '{DEFAULT_ROOT}/' relative to {Path.cwd()}"
        )
        hint = ""
        if not root.is_dir():
            hint = f" (the data root {root.resolve()} does not exist)"
        elif not (root / dataset).is_dir():
            hint = f" (no folder '{dataset}' under the data root {root.resolve()})"
        raise DataError(
            f"{dataset}: file '{relpath}' not found: expected {path.resolve()}{hint}; "
            f"data root from {src}. Set {ENV_VAR} to the folder that holds the datasets "
            f"(e.g. export {ENV_VAR}=/path/to/datasets)."
        )
    return path


# ---------------------------------------------------------------------------
# File-level checks shared by the loaders (every failure is a DataError naming
# dataset, file, field and row).
# ---------------------------------------------------------------------------


def read_text(dataset: str, relpath: str, path=None) -> str:
    """The text of a required data file (``path``, default ``require_file(dataset, relpath)``);
    DataError naming the file and line for a file that is not UTF-8 text (a binary file, a
    Latin-1 character) or cannot be read."""
    path = require_file(dataset, relpath) if path is None else Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{dataset}: file '{relpath}' cannot be read ({exc.strerror or exc})") from None
    if b"\0" in raw:
        line = raw.count(b"\n", 0, raw.index(b"\0")) + 1
        raise DataError(f"{dataset}: file '{relpath}' line {line}: a binary file (NUL bytes), not a text table")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise DataError(
            f"{dataset}: file '{relpath}' line {line}: not UTF-8 text (byte 0x{raw[exc.start]:02x}): "
            f"give the file as published (plain ASCII numbers)"
        ) from None


def load_mat(dataset: str, relpath: str) -> tuple[dict, Path]:
    """``scipy.io.loadmat`` of a required file; DataError if it is missing or unreadable."""
    import scipy.io

    path = require_file(dataset, relpath)
    try:
        mat = scipy.io.loadmat(str(path))
    except Exception as exc:  # corrupt / not a MAT file
        raise DataError(f"{dataset}: cannot read '{relpath}' ({path}) as a MAT file: {exc}") from exc
    return mat, path


def mat_var(
    mat: dict,
    name: str,
    dataset: str,
    relpath: str,
    *,
    vector: bool = False,
    shape: tuple | None = None,
    dtype=np.float64,
) -> np.ndarray:
    """Variable ``name`` of a loaded MAT file as a float array.

    Args:
        vector: require a 1×N, N×1 or N array and return it flattened to (N,).
        shape: required shape (None entries match anything), checked after flattening.
    """
    if name not in mat:
        have = sorted(k for k in mat if not k.startswith("__"))
        raise DataError(f"{dataset}: file '{relpath}' has no variable '{name}' (it has {have})")
    a = np.asarray(mat[name])
    if not np.issubdtype(a.dtype, np.number) and a.dtype != bool:
        raise DataError(f"{dataset}: file '{relpath}' field '{name}' is not numeric (dtype {a.dtype})")
    a = a.astype(dtype)
    if vector:
        if a.ndim > 2 or (a.ndim == 2 and min(a.shape) > 1 and a.size > 0):
            raise DataError(
                f"{dataset}: file '{relpath}' field '{name}' has shape {a.shape}, expected a vector (1×N or N×1)"
            )
        a = a.reshape(-1)
    if shape is not None:
        ok = a.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, a.shape))
        if not ok:
            want = "×".join("N" if s is None else str(s) for s in shape)
            raise DataError(f"{dataset}: file '{relpath}' field '{name}' has shape {a.shape}, expected {want}")
    return a


def check_finite(
    a: np.ndarray, dataset: str, relpath: str, field: str, row_offset: int = 0, row_name: str = "row"
) -> None:
    """DataError naming the first row (0-based + ``row_offset``) holding NaN or inf, and in a
    wide row (a 361-beam laser scan) the first bad column and how many are bad, not every value."""
    a = np.asarray(a)
    if a.size == 0:
        return
    flat = a.reshape(a.shape[0], -1)
    bad = ~np.isfinite(flat).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        row = flat[i]
        if row.size <= 8:
            shown = np.asarray(a[i]).tolist()
        else:
            cols = np.nonzero(~np.isfinite(row))[0]
            shown = f"{cols.size} of {row.size} values, the first at column {int(cols[0])} ({row[cols[0]]!r})"
        raise DataError(
            f"{dataset}: file '{relpath}' field '{field}' has NaN or inf at {row_name} {i + row_offset}: {shown}"
        )


def check_increasing(
    t: np.ndarray,
    dataset: str,
    relpath: str,
    field: str,
    *,
    strict: bool = False,
    row_offset: int = 0,
    row_name: str = "row",
    lines=None,
) -> None:
    """DataError naming the first row where the timestamps go backwards (or repeat if strict);
    with ``lines`` (the 1-based file line of each row, text files) the line as well."""
    t = np.asarray(t)
    d = np.diff(t)
    bad = np.nonzero(d <= 0 if strict else d < 0)[0]
    if bad.size:
        i = int(bad[0]) + 1
        what = "does not increase" if strict else "goes backwards"
        at = (
            f"line {int(np.asarray(lines)[i])} ({row_name} {i + row_offset})"
            if lines is not None
            else f"{row_name} {i + row_offset}"
        )
        raise DataError(
            f"{dataset}: file '{relpath}' field '{field}' {what} at {at} "
            f"({float(t[i - 1])!r} -> {float(t[i])!r}): timestamps must be "
            f"{'strictly increasing' if strict else 'non-decreasing'}"
        )


def check_lengths(dataset: str, relpath: str, **fields: np.ndarray) -> int:
    """DataError unless all the named arrays have the same first dimension; returns it."""
    lens = {k: int(np.asarray(v).shape[0]) for k, v in fields.items()}
    if len(set(lens.values())) > 1:
        raise DataError(f"{dataset}: file '{relpath}' fields have different lengths: {lens}")
    return next(iter(lens.values())) if lens else 0
