"""Training checkpoints: one file, written atomically (temp file + ``os.replace``).

Layout::

    b"DSLAMCKPT1\\n" | uint64 little-endian header length | header (UTF-8 JSON) |
    eqx.tree_serialise_leaves((model, opt_state, key))

(with ``train.ema_decay`` the ``opt_state`` slot of ``last.eqx`` holds ``(optimiser state,
parameter average)``, and ``checkpoint.eqx``'s model is the average).

The JSON header holds everything needed to rebuild the pytree skeleton before the
leaves are read (the resolved config as YAML text, the correction's static input
scales, the dtype) plus the loop state (epoch, step, best validation loss, patience
counter, history rows). ``checkpoint.eqx`` is the best model (for ``dslam eval``),
``last.eqx`` the end of the last completed epoch (for ``--resume``).
"""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path
from typing import Any, Optional

import equinox as eqx
import jax
import yaml

from dslam.config import config_from_dict, config_to_dict
from dslam.config.loader import parse_yaml_value
from dslam.filter.build import build_model, dtype_of
from dslam.io import atomic_write_bytes
from dslam.learn.correction import make_correction
from dslam.learn.optim import make_optimizer, trainable_spec

MAGIC = b"DSLAMCKPT1\n"
FORMAT_VERSION = 1
BEST = "checkpoint.eqx"
LAST = "last.eqx"


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or does not fit the requested model."""


def atomic_write(path, data: bytes) -> None:
    """Atomic write (see :func:`dslam.io.atomic_write_bytes`)."""
    atomic_write_bytes(path, data)


def config_text(cfg) -> str:
    return yaml.safe_dump(config_to_dict(cfg), sort_keys=False, default_flow_style=None, width=1000)


def config_from_text(text: str, source: str = "checkpoint"):
    return config_from_dict(parse_yaml_value(text), source)


def save(path, header: dict, model, opt_state=None, key=None) -> None:
    """Write ``(model, opt_state, key)`` and the JSON ``header`` atomically to ``path``."""
    head = dict(header, format=FORMAT_VERSION, has_opt_state=opt_state is not None, has_key=key is not None)
    hbytes = json.dumps(head, allow_nan=True).encode("utf-8")
    buf = io.BytesIO()
    buf.write(MAGIC)
    buf.write(struct.pack("<Q", len(hbytes)))
    buf.write(hbytes)
    eqx.tree_serialise_leaves(buf, (model, opt_state, key))
    atomic_write(path, buf.getvalue())


def read_header(path) -> tuple[dict, bytes]:
    """(header dict, the serialised leaves) of a checkpoint file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    if path.is_dir():
        raise CheckpointError(f"{path}: is a folder, not a checkpoint file (give e.g. {path / 'checkpoint.eqx'})")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"{path}: cannot be read ({e.strerror or e})") from None
    if len(data) < len(MAGIC) and data and MAGIC.startswith(data):
        raise CheckpointError(
            f"{path}: truncated ({len(data)} bytes): the write was cut off; use another "
            f"checkpoint (last.eqx / checkpoint.eqx) or retrain"
        )
    if not data.startswith(MAGIC):
        raise CheckpointError(f"{path}: not a dslam checkpoint (bad magic)")
    start = len(MAGIC) + 8
    if len(data) < start:
        raise CheckpointError(
            f"{path}: truncated ({len(data)} bytes, the file ends inside its header): the "
            f"write was cut off; use another checkpoint (last.eqx / checkpoint.eqx) or retrain"
        )
    n = struct.unpack("<Q", data[len(MAGIC) : start])[0]
    if len(data) < start + n:
        raise CheckpointError(
            f"{path}: truncated ({len(data)} bytes, the header alone needs {start + n}): the "
            f"write was cut off; use another checkpoint (last.eqx / checkpoint.eqx) or retrain"
        )
    try:
        header = json.loads(data[start : start + n].decode("utf-8"))
    except ValueError as e:
        raise CheckpointError(f"{path}: unreadable header: {e}") from e
    if header.get("format") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format {header.get('format')} != {FORMAT_VERSION}")
    return header, data[start + n :]


def load(path, model_like, opt_like: Any = None, key_like: Any = None):
    """(header, model, opt_state, key) with leaves read into the given skeletons."""
    header, leaves = read_header(path)
    if opt_like is None and header["has_opt_state"]:
        raise CheckpointError(f"{path}: holds an optimiser state; pass its skeleton")
    like = (model_like, opt_like if header["has_opt_state"] else None, key_like if header["has_key"] else None)
    try:
        model, opt_state, key = eqx.tree_deserialise_leaves(io.BytesIO(leaves), like)
    except Exception as e:  # shape / structure mismatch, or a file cut short
        want = io.BytesIO()
        try:
            eqx.tree_serialise_leaves(want, like)  # the bytes the skeleton's leaves take
        except Exception:
            want = None
        if want is not None and len(leaves) < len(want.getvalue()):
            raise CheckpointError(
                f"{path}: truncated ({len(leaves)} of the {len(want.getvalue())} bytes its "
                f"parameters need): the write was cut off; use another checkpoint "
                f"(last.eqx / checkpoint.eqx) or retrain"
            ) from None
        raise CheckpointError(f"{path}: the stored parameters do not fit the model built from its config: {e}") from e
    return header, model, opt_state, key


def rebuild_model(header: dict, cfg_override=None):
    """The model skeleton described by a checkpoint header (config + correction scales)."""
    cfg = config_from_text(header["config_yaml"])
    dtype = dtype_of(cfg)
    key = jax.random.PRNGKey(0)
    corr = None
    if header.get("scales") is not None:
        corr = make_correction(cfg, header["scales"], key, dtype)
    model = build_model(cfg if cfg_override is None else cfg_override, correction=corr).astype(dtype)
    return cfg, model


def load_model(path, cfg: Optional[Any] = None):
    """(header, trained SlamModel, checkpoint config) from a checkpoint file.

    The checkpoint's config defines the learned structure (noise, correction); the
    rest of the model (gates, capacity, geometry, association) comes from ``cfg``
    if given (see ``dslam.learn.train.eval_model``).
    """
    header, _ = read_header(path)
    ck_cfg, like = rebuild_model(header)
    if header["has_opt_state"]:
        _, model, _, _ = _load_model_only(path, header, like)
    else:
        key_like = jax.random.PRNGKey(0) if header["has_key"] else None
        _, model, _, _ = load(path, like, None, key_like)
    return header, model, ck_cfg


def _load_model_only(path, header, like):
    """Read a checkpoint with an optimiser state, rebuilding that skeleton too."""
    opt_like = optimiser_skeleton(header, like)
    key_like = jax.random.PRNGKey(0) if header["has_key"] else None
    return load(path, like, opt_like, key_like)


def optimiser_skeleton(header: dict, model_like):
    """An optimiser state skeleton for a checkpoint (structure only): the optimiser's state, or
    ``(its state, the parameter average)`` with ``train.ema_decay`` (see :func:`dslam.learn.optim.ema_update`)."""
    cfg = config_from_text(header["config_yaml"])
    trainable, _ = eqx.partition(model_like, trainable_spec(model_like, cfg.net.learn_noise, cfg.train.freeze))
    opt = make_optimizer(cfg.train.clip_norm).init(trainable)
    return (opt, trainable) if cfg.train.ema_decay > 0 else opt
