"""Atomic file writes: nothing half-written survives a crash (and :func:`load_module`, which
the scripts use to load one another)."""

from __future__ import annotations

import importlib.util
import io
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from dslam.errors import OutputError


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file in the same folder, fsync, then ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def check_output_dir(path, what: str = "--out") -> Path:
    """``path`` as a Path if it is (or can be made) a writable folder, else :class:`OutputError`.

    Checked before any work, so that a run never fails after its filter run because of its
    folder: ``path`` must not be a file, its nearest existing ancestor must be a folder, and a
    file can be created there (tried, not guessed from permission bits). Creates nothing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{what} {path}: is a file, not a folder: give a folder (new or existing) for the outputs")
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise OutputError(f"{what} {path}: {probe} is a file, so no folder can be made there: give another folder")
    try:
        fd, tmp = tempfile.mkstemp(dir=probe, prefix=".dslam_write_probe.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputError(
            f"{what} {path}: cannot write in {probe} ({exc.strerror or exc}): give a writable folder"
        ) from None
    return path


def staging_dir(out_dir) -> Path:
    """A new empty hidden folder beside ``out_dir`` (same file system) to write a run into;
    :func:`publish_dir` then moves it into place."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.staging-"))


def publish_dir(staging, out_dir, owned=(), marker: str = "summary.json") -> None:
    """Move every file written in ``staging`` into ``out_dir`` so that it holds one consistent run.

    The old ``marker`` (summary.json) goes first, the new one last: a crash in between leaves a
    folder without a summary (visibly incomplete), never a new summary beside an old figure.
    Files named in ``owned`` that this run did not write (``map.png`` of an earlier run with
    plots, ``table_5_2.md`` of a car-park run under a simulator run) are removed; anything else
    in ``out_dir`` (other runs' folders, the user's files) is left alone. ``staging`` is removed."""
    staging, out_dir = Path(staging), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    new = sorted(p.name for p in staging.iterdir() if p.is_file())
    if (out_dir / marker).exists():
        os.unlink(out_dir / marker)
    for name in new:
        if name != marker:
            os.replace(staging / name, out_dir / name)
    for name in owned:
        if name not in new and name != marker and (out_dir / name).is_file():
            os.unlink(out_dir / name)
    if marker in new:
        os.replace(staging / marker, out_dir / marker)
    for p in staging.iterdir():  # (nothing but the files moved is written there)
        if p.is_file():
            p.unlink()
    staging.rmdir()


def write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if np.isfinite(x) else None
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def write_json(path, obj) -> None:
    """JSON with NumPy scalars/arrays converted and non-finite floats as null."""
    write_text(path, json.dumps(_jsonable(obj), indent=2, sort_keys=False) + "\n")


def command_line(prefix: str, argv=None) -> str:
    """The command a report records: ``prefix`` (e.g. ``"python scripts/x.py"``) and the
    arguments (``argv``, default ``sys.argv[1:]``) quoted for a POSIX shell, so that a
    pasted command runs as it ran (``--labels 'robot 1 (fold 1)'``, not a syntax error)."""
    import shlex

    args = list(sys.argv[1:] if argv is None else argv)
    return f"{prefix} {shlex.join(args)}".strip()


def write_report(md_path, lines: list, data) -> Path:
    """A results report: the markdown ``lines`` at ``md_path`` and ``data`` as JSON beside it
    (the same name, ``.json``); returns the JSON path."""
    md_path = Path(md_path)
    write_text(md_path, "\n".join(lines) + "\n")
    write_json(md_path.with_suffix(".json"), data)
    return md_path.with_suffix(".json")


def write_npz(path, **arrays) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    atomic_write_bytes(path, buf.getvalue())


def write_tum(path, t, pose, mask=None) -> None:
    """A planar trajectory in the TUM format that evo and most SLAM tools read: one line
    ``timestamp x y z qx qy qz qw`` per pose, z = 0 and the yaw-only unit quaternion
    ``(0, 0, sin(theta/2), cos(theta/2))``.

    Args:
        path: file to write (atomically).
        t: (T,) timestamps [s].
        pose: (T, 3) poses ``(x, y, theta)``.
        mask: optional (T,) bool; only the rows where it holds are written (e.g. the
            steps with ground truth).
    """
    t = np.asarray(t, np.float64).reshape(-1)
    pose = np.asarray(pose, np.float64)
    if pose.ndim != 2 or pose.shape[1] != 3 or pose.shape[0] != t.shape[0]:
        raise ValueError(f"write_tum: pose {pose.shape} must be (T, 3) with T = len(t) = {t.shape[0]}")
    keep = np.ones(t.shape[0], bool) if mask is None else np.asarray(mask, bool).reshape(-1)
    half = 0.5 * pose[keep, 2]
    rows = np.column_stack(
        [
            t[keep],
            pose[keep, 0],
            pose[keep, 1],
            np.zeros(half.shape),
            np.zeros(half.shape),
            np.zeros(half.shape),
            np.sin(half),
            np.cos(half),
        ]
    )
    buf = io.StringIO()
    np.savetxt(buf, rows, fmt="%.9f %.9f %.9f %.1f %.1f %.1f %.12f %.12f")
    write_text(path, buf.getvalue())


def save_figure(fig, path, dpi: int = 120) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", dpi=dpi, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def load_module(path):
    """The Python file ``path`` as a module, executed once: later calls return the same module
    (kept in ``sys.modules`` under a name made from the resolved path). The scripts in
    ``scripts/`` are not a package; they load one another with this."""
    path = Path(path).resolve()
    name = "dslam_file_" + "".join(c if c.isalnum() else "_" for c in str(path.with_suffix("")))
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None or not path.is_file():
            raise FileNotFoundError(f"{path}: not a Python file to load")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        try:
            spec.loader.exec_module(mod)
        except BaseException:
            del sys.modules[name]
            raise
    return sys.modules[name]
