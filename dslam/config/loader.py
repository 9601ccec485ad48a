"""Generic loader for the typed, frozen configuration dataclasses.

Everything here is driven by the schema itself (``dataclasses.fields`` plus
``typing.get_type_hints``), so a field added to :mod:`dslam.config.schema` is
loaded, validated, dumped, hashed and overridable without touching this file.

Pipeline of :func:`load_config`::

    YAML file(s) --(base:/defaults: inheritance, each file validated on its own)-->
    merged tree --(--set overrides, each validated on its own)--> tree
    --(validated build)--> Config

All user-facing failures raise :class:`ConfigError`, whose message starts with
the source (file path, ``--set KEY=VALUE``, ...) and names the dotted key.

Supported field annotations: ``bool``, ``int``, ``float``, ``str``, nested
dataclasses, ``Optional[X]`` / ``X | None`` (and other unions, tried in order),
``Literal[...]``, ``tuple[X, ...]`` (length >= 1 unless the field's default is
the empty tuple) and fixed-length ``tuple[X, Y, Z]``.

Field metadata understood: ``range=(lo, hi)`` (inclusive, ``None`` = open),
``positive=True`` (> 0), ``nonneg=True`` (>= 0), ``choices=(...)``; all apply
elementwise to tuples and are skipped for ``None``.  Other metadata (``doc``)
is ignored.

YAML parsing uses a ``SafeLoader`` subclass that also reads YAML 1.2 style
floats without a dot (``1e-3``), which plain PyYAML would return as a string.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import numbers
import os
import re
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from dslam.errors import ConfigError
from dslam.io import write_text

from .schema import Config

__all__ = [
    "ConfigError",
    "load_config",
    "config_from_dict",
    "config_to_dict",
    "dump_config",
    "config_hash",
    "replace_path",
    "flat_keys",
    "apply_overrides",
    "load_yaml_tree",
    "parse_yaml_value",
]

BASE_KEYS = ("base", "defaults")
"""Top-level keys of a YAML file naming the file(s) it inherits from."""


# ConfigError lives in dslam.errors (the lowest layer: the models raise it too); importable from here.


# --------------------------------------------------------------------------- YAML


class _Loader(yaml.SafeLoader):
    """SafeLoader that also resolves ``1e-3`` / ``5E+2`` (no dot) as floats, and refuses a key
    given twice in one mapping (plain YAML keeps the last one, silently: a second ``data:``
    section would replace the first whole)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # '<<: *anchor' merges; its keys may be overridden
                continue
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, typing.Hashable):
                continue  # SafeLoader's own error follows
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    "while reading a mapping",
                    node.start_mark,
                    f"the key {key!r} is given twice (line {key_node.start_mark.line + 1}); keep one",
                    key_node.start_mark,
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


class _Dumper(yaml.SafeDumper):
    """SafeDumper that quotes strings :class:`_Loader` would read back as floats."""


_FLOAT_NO_DOT = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
    re.X,
)
for _cls in (_Loader, _Dumper):  # add_implicit_resolver copies the table: SafeLoader is untouched
    _cls.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_NO_DOT, list("-+0123456789."))
del _cls


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    """Lists of scalars inline (``[0.7, 7.0]``), everything else block style."""
    flat = all(not isinstance(v, (list, tuple, Mapping)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)


_Dumper.add_representer(list, _represent_list)


def parse_yaml_value(text: str) -> Any:
    """Parse a YAML document (a file's text or a ``--set`` value) safely."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader


# --------------------------------------------------------------------------- helpers


def _show(value: Any) -> str:
    """Render a value the way a YAML user wrote it (null/true/false, quoted strings)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {_show(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _type_name(value: Any) -> str:
    """YAML-flavoured name of a value's type, for error messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, Mapping):
        return "mapping"
    if isinstance(value, (list, tuple)):
        return "list"
    return type(value).__name__


def _fail(source: str | None, message: str) -> typing.NoReturn:
    raise ConfigError(f"{source}: {message}" if source else message)


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _schema_fields(cls: type) -> dict[str, tuple[dataclasses.Field, Any]]:
    """``name -> (field, resolved type)`` for the init fields of a dataclass type."""
    hints = typing.get_type_hints(cls)
    return {f.name: (f, hints[f.name]) for f in dataclasses.fields(cls) if f.init}


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _all_dotted_keys(cls: type, prefix: str = "") -> list[str]:
    """Every dotted key of a schema: sections and leaves."""
    out = []
    for name, (_, tp) in _schema_fields(cls).items():
        key = _join(prefix, name)
        out.append(key)
        if _is_dataclass_type(tp):
            out.extend(_all_dotted_keys(tp, key))
    return out


def _unknown_key(source: str | None, key: str, cls: type, prefix: str, root: type) -> typing.NoReturn:
    """Raise the unknown-key error with the closest valid key as a suggestion."""
    name = key.rsplit(".", 1)[-1]
    local = difflib.get_close_matches(name, list(_schema_fields(cls)), n=1)
    if local:
        guesses = [_join(prefix, local[0])]
    else:  # maybe a valid key in the wrong section
        everywhere = _all_dotted_keys(root)
        guesses = [k for k in everywhere if k.rsplit(".", 1)[-1] == name][:3] or difflib.get_close_matches(
            key, everywhere, n=1
        )
    if guesses:
        hint = " (did you mean " + " or ".join(f"'{g}'" for g in guesses) + "?)"
    else:
        hint = f" (valid keys here: {', '.join(_schema_fields(cls))})"
    _fail(source, f"unknown key '{key}'{hint}")


def _default_of(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return dataclasses.MISSING


# --------------------------------------------------------------------------- type conversion


def _plural(tp: Any) -> str:
    name = _expected(tp)
    return f"{name}s" if name.isidentifier() else f"({name})"


def _expected(tp: Any) -> str:
    """Human-readable name of an annotation."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is type(None):
        return "null"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_expected(a) for a in args)
    if origin is typing.Literal:
        return "one of " + ", ".join(_show(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_plural(args[0])}"
        if args and len(set(args)) == 1:
            return f"list of {len(args)} {_plural(args[0])}"
        return "list [" + ", ".join(_expected(a) for a in args) + "]"
    if _is_dataclass_type(tp):
        return "mapping"
    return getattr(tp, "__name__", str(tp))


class _Mismatch(Exception):
    """Internal: a value does not fit an annotation (turned into ConfigError by the caller)."""

    def __init__(self, key: str, value: Any, message: str):
        super().__init__(message)
        self.key, self.value, self.message = key, value, message


def _convert(
    tp: Any,
    value: Any,
    key: str,
    field_: dataclasses.Field | None,
    source: str | None,
    root: type,
    together: bool = True,
) -> Any:
    """Check ``value`` against annotation ``tp`` and return it in canonical form."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)

    if _is_dataclass_type(tp):
        if isinstance(value, tp):
            value = config_to_dict(value)
        if not isinstance(value, Mapping):
            raise _Mismatch(key, value, f"expected a mapping (section '{key}'), got {_type_name(value)}")
        return _build(tp, value, key, source, root, together)

    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        members = [a for a in args if a is not type(None)]
        errors = []
        for member in members:
            try:
                return _convert(member, value, key, field_, source, root, together)
            except _Mismatch as exc:
                errors.append(exc)
        if len(members) == 1:  # Optional[X]: X's own message, mention null
            exc = errors[0]
            if exc.key == key:  # "expected float, ..." -> "expected float or null, ..."
                exc.message = exc.message.replace(f"expected {_expected(members[0])}", f"expected {_expected(tp)}", 1)
            raise exc
        raise _Mismatch(key, value, f"expected {_expected(tp)}, got {_type_name(value)}")

    if origin is typing.Literal:
        if any(value == a and isinstance(value, bool) == isinstance(a, bool) for a in args):
            return value
        raise _Mismatch(key, value, f"must be {_expected(tp)}")

    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise _Mismatch(key, value, f"expected {_expected(tp)}, got {_type_name(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            min_len = 0 if field_ is not None and _default_of(field_) == () else 1
            if len(value) < min_len:
                raise _Mismatch(
                    key, value, f"expected {_expected(tp)} with at least {min_len} element, got an empty list"
                )
            elem_types = [args[0]] * len(value)
        else:
            if len(value) != len(args):
                raise _Mismatch(key, value, f"expected {_expected(tp)}, got {len(value)} element(s)")
            elem_types = list(args)
        return tuple(
            _convert(et, v, f"{key}[{i}]", None, source, root) for i, (et, v) in enumerate(zip(elem_types, value))
        )

    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return int(value)
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            if math.isfinite(value) and float(value).is_integer():
                return int(value)
            raise _Mismatch(key, value, f"expected int, got non-integral {_type_name(value)}")
    elif tp is float:
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            value = float(value)
            if not math.isfinite(value):
                raise _Mismatch(key, value, f"expected a finite float, got {'NaN' if math.isnan(value) else value}")
            return value
    elif tp is str:
        if isinstance(value, str):
            return value
    else:
        raise TypeError(f"config loader: unsupported annotation {tp!r} for '{key}'")
    raise _Mismatch(key, value, f"expected {_expected(tp)}, got {_type_name(value)}")


# --------------------------------------------------------------------------- range metadata


def _interval(lo: Any, hi: Any, lo_open: bool = False) -> str:
    left = "(" if lo is None or lo_open else "["
    right = ")" if hi is None else "]"
    return f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"


def _check_meta(meta: Mapping, value: Any, key: str) -> None:
    """Apply range/positive/nonneg/choices metadata elementwise; raise _Mismatch."""
    if value is None:
        return
    elements = value if isinstance(value, tuple) else (value,)
    for i, v in enumerate(elements):
        where = "" if not isinstance(value, tuple) else f"element {i} ({_show(v)}) "
        if "choices" in meta and v not in meta["choices"]:
            allowed = ", ".join(_show(c) for c in meta["choices"])
            raise _Mismatch(key, value, f"{where}must be one of {allowed}")
        if not isinstance(v, numbers.Real) or isinstance(v, bool):
            continue
        if meta.get("positive") and not v > 0:
            raise _Mismatch(key, value, f"{where}must be > 0 (allowed range {_interval(0, None, True)})")
        if meta.get("nonneg") and not v >= 0:
            raise _Mismatch(key, value, f"{where}must be >= 0 (allowed range {_interval(0, None)})")
        if "range" in meta:
            lo, hi = meta["range"]
            if (lo is not None and not v >= lo) or (hi is not None and not v <= hi):
                raise _Mismatch(key, value, f"{where}out of range (allowed range {_interval(lo, hi)})")


# --------------------------------------------------------------------------- building


def _build(cls: type, tree: Mapping, prefix: str, source: str | None, root: type, together: bool = True) -> Any:
    """Validate a (possibly partial) mapping against dataclass ``cls`` and instantiate it.

    Missing keys take the schema defaults; every given key is checked; with ``together``
    also each section's ``ORDERED`` field pairs (not for one ``--set`` on its own: the
    other field may come from the file or a later ``--set``).
    """
    fields = _schema_fields(cls)
    kwargs = {}
    for raw_key, value in tree.items():
        name = str(raw_key)
        key = _join(prefix, name)
        if name not in fields:
            _unknown_key(source, key, cls, prefix, root)
        field_, tp = fields[name]
        try:
            converted = _convert(tp, value, key, field_, source, root, together)
            _check_meta(field_.metadata, converted, key)
        except _Mismatch as exc:  # show the value as given, not as converted
            shown = value if exc.key == key else exc.value
            _fail(source, f"{exc.key} = {_show(shown)}: {exc.message}")
        kwargs[name] = converted
    for name, (field_, _) in fields.items():
        if name not in kwargs and _default_of(field_) is dataclasses.MISSING:
            _fail(source, f"missing required key '{_join(prefix, name)}'")
    obj = cls(**kwargs)
    for lo, hi in getattr(cls, "ORDERED", ()) if together else ():
        a, b = getattr(obj, lo), getattr(obj, hi)
        if not a < b:
            _fail(source, f"{_join(prefix, lo)} = {_show(a)} must be below {_join(prefix, hi)} = {_show(b)}")
    return obj


def config_from_dict(d: Mapping | None, source: str = "<dict>", *, schema: type = Config, together: bool = True) -> Any:
    """Validate a nested mapping and return the frozen ``schema`` instance.

    Missing keys take their defaults. ``source`` prefixes every error message.
    ``together=False``: a part of a config (one file of a ``base:`` chain), whose
    ``ORDERED`` pairs are checked only once the parts are merged.
    """
    if d is None:
        d = {}
    if not isinstance(d, Mapping):
        _fail(source, f"the top level must be a mapping, got {_type_name(d)}")
    cfg = _build(schema, d, "", source, schema, together)
    if together and not str(source).startswith("replace_path("):  # (one key at a time: a pair may change in two)
        _check_control_lengths(cfg, source)
    return cfg


#: Control dimension of each motion model (the length of noise.control_std / sim.control_std).
CONTROL_DIMS = {"ackermann": (2, "[m/s, deg]"), "unicycle": (2, "[m/s, deg/s]"), "se2": (3, "[m, m, deg]")}


def _check_control_lengths(cfg: Any, source: str | None) -> None:
    """Checks across keys, made when the config is loaded (not after the data, naming no file):
    assoc.new_gate >= assoc.gate, and noise.control_std (and sim.control_std where the simulator
    runs) with as many entries as motion.model has controls."""
    assoc = getattr(cfg, "assoc", None)
    if assoc is not None and hasattr(assoc, "gate") and hasattr(assoc, "new_gate") and assoc.new_gate < assoc.gate:
        _fail(source, f"assoc.new_gate = {_show(assoc.new_gate)}: must be >= assoc.gate ({_show(assoc.gate)})")
    motion, noise = getattr(cfg, "motion", None), getattr(cfg, "noise", None)
    if motion is None or noise is None or getattr(motion, "model", None) not in CONTROL_DIMS:
        return
    n, units = CONTROL_DIMS[motion.model]
    specs = [getattr(getattr(cfg, "data", None), "spec", "") or ""]
    specs += list(getattr(getattr(cfg, "train", None), "train_data", ()) or ())
    keys = [("noise.control_std", noise.control_std)]
    if hasattr(cfg, "sim") and any(str(sp).split(":")[0] == "sim" for sp in specs):
        keys.insert(0, ("sim.control_std", cfg.sim.control_std))
    bad = [f"{k} = {_show(list(v))} has {len(v)} entries" for k, v in keys if len(v) != n]
    if bad:
        _fail(
            source,
            f"{'; '.join(bad)}: motion.model '{motion.model}' needs {n} {units} (ackermann / unicycle: 2, se2: 3)",
        )


def config_to_dict(cfg: Any) -> dict:
    """Plain, YAML/JSON-serialisable nested dict of a config (tuples become lists)."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if isinstance(value, Mapping):
            return {str(k): plain(v) for k, v in value.items()}
        return value

    if not (dataclasses.is_dataclass(cfg) and not isinstance(cfg, type)):
        raise TypeError(f"config_to_dict expects a dataclass instance, got {type(cfg).__name__}")
    return plain(cfg)


def flat_keys(cfg: Any) -> dict[str, Any]:
    """Map every dotted leaf key (``noise.range_std_m``) to its value, in schema order."""
    out: dict[str, Any] = {}

    def walk(obj: Any, prefix: str) -> None:
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            key = _join(prefix, f.name)
            if dataclasses.is_dataclass(value) and not isinstance(value, type):
                walk(value, key)
            else:
                out[key] = value

    walk(cfg, "")
    return out


def config_hash(cfg: Any) -> str:
    """Stable 12-hex-digit sha256 prefix of the canonical (sorted-key) JSON of the config."""
    canonical = json.dumps(config_to_dict(cfg), sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:12]


# --------------------------------------------------------------------------- dotted keys


def _resolve(schema: type, dotted: str, source: str | None) -> list[str]:
    """Split and check a dotted key against the schema; return its parts."""
    parts = dotted.split(".")
    if not dotted or any(not p for p in parts):
        _fail(source, f"malformed key '{dotted}'")
    cls, prefix = schema, ""
    for i, part in enumerate(parts):
        fields = _schema_fields(cls)
        key = _join(prefix, part)
        if part not in fields:
            _unknown_key(source, key, cls, prefix, schema)
        tp = fields[part][1]
        if i < len(parts) - 1:
            if not _is_dataclass_type(tp):
                _fail(source, f"'{key}' is a value, not a section, so '{dotted}' does not exist")
            cls = tp
        prefix = key
    return parts


def _nest(parts: Sequence[str], value: Any) -> dict:
    """``['a', 'b'], v -> {'a': {'b': v}}``."""
    tree: Any = value
    for part in reversed(parts):
        tree = {part: tree}
    return tree


def _deep_merge(base: Mapping, child: Mapping) -> dict:
    """New dict: ``child`` over ``base``, merging nested mappings (lists are replaced)."""
    out = dict(base)
    for k, v in child.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def apply_overrides(tree: Mapping, overrides: Sequence[str], *, schema: type = Config) -> dict:
    """Apply ``KEY=VALUE`` override strings (``--set``) to a raw config tree.

    The value is parsed as YAML (``[0.5, 5]``, ``known``, ``null``, ``{a: 1}``).
    Each override is checked on its own (key exists, value fits type and range)
    and errors name it as ``--set KEY=VALUE``. A mapping value deep-merges into
    the section; anything else replaces. Later overrides win. Returns a new dict.
    """
    if isinstance(overrides, str):
        raise TypeError("apply_overrides expects a list of 'KEY=VALUE' strings, not one string")
    out = dict(tree or {})
    for item in overrides:
        label = f"--set {item}"
        if "=" not in item:
            _fail(label, "expected KEY=VALUE (e.g. --set noise.range_std_m=0.2)")
        dotted, text = item.split("=", 1)
        dotted = dotted.strip()
        parts = _resolve(schema, dotted, label)
        try:
            value = parse_yaml_value(text)
        except yaml.YAMLError as exc:
            _fail(label, f"cannot parse value {text!r} as YAML: {exc}")
        patch = _nest(parts, value)
        _build(schema, patch, "", label, schema, together=False)  # validate this override alone
        out = _deep_merge(out, patch)
    return out


def replace_path(cfg: Any, dotted_key: str, value: Any) -> Any:
    """New validated config with the value at ``dotted_key`` replaced (whole, for sections).

    Used by sweeps; errors read ``replace_path(noise.range_std_m): ...``.
    """
    schema = type(cfg)
    source = f"replace_path({dotted_key})"
    parts = _resolve(schema, dotted_key, source)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = config_to_dict(value)
    tree = config_to_dict(cfg)
    node = tree
    for part in parts[:-1]:
        node = node[part]
    node[parts[-1]] = value
    return config_from_dict(tree, source, schema=schema)


# --------------------------------------------------------------------------- files


def read_config_text(path: str | os.PathLike, source: str | None = None, what: str = "file") -> str:
    """The text of a config or sweep file, or ConfigError naming ``source`` (default ``path``):
    not found, a folder, unreadable, binary (NUL bytes) or not UTF-8 (with the line, column and
    byte, e.g. a degree sign saved as Latin-1). The one place such files are read."""
    source = os.path.normpath(os.fspath(path)) if source is None else source
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        _fail(source, f"{what} not found")
    except IsADirectoryError:
        _fail(source, f"is a folder, not a {what}")
    except OSError as exc:
        _fail(source, f"cannot read the {what}: {exc.strerror or exc}")
    if b"\0" in raw:
        _fail(source, f"a binary file (NUL bytes), not YAML text: give a YAML {what}")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        col = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        _fail(
            source,
            f"not UTF-8 text: byte 0x{raw[exc.start]:02x} at line {line}, column {col} "
            f"(a character such as a degree sign saved as Latin-1?): save the {what} as UTF-8",
        )


def _read_yaml(path: str, source: str) -> dict:
    text = read_config_text(path, source)
    try:
        data = parse_yaml_value(text)
    except yaml.YAMLError as exc:
        _fail(source, f"invalid YAML: {exc}")
    if data is None or data == {}:
        _fail(
            source,
            "the file is empty (no settings, only comments or '{}'): an empty config would run on "
            "the schema defaults; give at least name: and data.spec: (or the settings you mean)",
        )
    if not isinstance(data, Mapping):
        _fail(source, f"the top level must be a mapping, got {_type_name(data)}")
    return dict(data)


def _base_list(tree: Mapping, source: str) -> list[str]:
    present = [k for k in BASE_KEYS if k in tree]
    if len(present) > 1:
        _fail(source, f"use either '{BASE_KEYS[0]}' or '{BASE_KEYS[1]}', not both")
    if not present:
        return []
    bases = tree[present[0]]
    if bases is None:
        return []
    if isinstance(bases, str):
        bases = [bases]
    if not isinstance(bases, list) or not all(isinstance(b, str) and b for b in bases):
        _fail(source, f"{present[0]} = {_show(bases)}: expected a file name or a list of file names")
    return bases


def load_yaml_tree(path: str, *, schema: type = Config, _stack: tuple[str, ...] = ()) -> dict:
    """Raw merged tree of a YAML file and its ``base:``/``defaults:`` chain.

    Base paths are relative to the including file's directory; a list is applied
    in order, then the file itself on top. Each file is validated on its own, so
    errors name the file that holds the bad key. Cycles raise ConfigError.
    """
    source = os.path.normpath(path)
    real = os.path.realpath(path)
    if real in _stack:
        chain = " -> ".join([os.path.relpath(p) for p in _stack] + [os.path.relpath(real)])
        _fail(source, f"inheritance cycle: {chain}")
    tree = _read_yaml(path, source)
    bases = _base_list(tree, source)
    own = {k: v for k, v in tree.items() if k not in BASE_KEYS}
    config_from_dict(own, source, schema=schema, together=False)  # validate this file's own keys
    merged: dict = {}
    here = os.path.dirname(path)
    for base in bases:
        base_path = os.path.join(here, os.path.expanduser(base))
        if not os.path.exists(base_path):
            _fail(source, f"base file '{base}' not found (looked for {os.path.normpath(base_path)})")
        merged = _deep_merge(merged, load_yaml_tree(base_path, schema=schema, _stack=_stack + (real,)))
    return _deep_merge(merged, own)


def load_config(path: str | os.PathLike | None, overrides: Sequence[str] = (), *, schema: type = Config) -> Any:
    """Load, merge, override and validate a configuration; nothing else runs first.

    ``path=None`` starts from the schema defaults.
    """
    if path is None:
        tree, source = {}, "<defaults>"
    else:
        path = os.fspath(path)
        tree, source = load_yaml_tree(path, schema=schema), os.path.normpath(path)
    tree = apply_overrides(tree, overrides, schema=schema)
    return config_from_dict(tree, source, schema=schema)


def dump_config(cfg: Any, path: str | os.PathLike) -> None:
    """Write ``cfg`` as YAML atomically (temp file in the same directory, then ``os.replace``)."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    text = f"# dslam config, config_hash: {config_hash(cfg)}\n" + yaml.dump(
        config_to_dict(cfg), Dumper=_Dumper, sort_keys=False, default_flow_style=False, allow_unicode=True, width=1000
    )
    write_text(path, text)
