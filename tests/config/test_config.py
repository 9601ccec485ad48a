"""Tests for the typed configuration loader (dslam.config)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import typing

import pytest

from dslam.config import (
    Config,
    ConfigError,
    NoiseConfig,
    apply_overrides,
    config_from_dict,
    config_hash,
    config_to_dict,
    dump_config,
    flat_keys,
    load_config,
    replace_path,
)
from dslam.config import schema as schema_mod


def write(path, text: str) -> str:
    """Write a dedented YAML file (creating directories) and return its path as str."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return str(path)


def error_of(fn, *args, **kwargs) -> str:
    """Message of the ConfigError raised by fn(*args, **kwargs)."""
    with pytest.raises(ConfigError) as info:
        fn(*args, **kwargs)
    return str(info.value)


# --------------------------------------------------------------------------- defaults / schema


def test_defaults_and_empty_inputs():
    assert config_from_dict({}) == Config()
    assert config_from_dict(None) == Config()
    assert load_config(None) == Config()


def test_config_error_is_value_error():
    assert issubclass(ConfigError, ValueError)


def test_schema_metadata_keys_are_known():
    """A typo in schema metadata (e.g. 'postive') would silently disable a check."""
    known = {"range", "positive", "nonneg", "choices", "doc"}

    def walk(cls):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            assert set(f.metadata) <= known, (cls.__name__, f.name, set(f.metadata) - known)
            if "range" in f.metadata:
                lo, hi = f.metadata["range"]
                assert lo is None or hi is None or lo <= hi
            if dataclasses.is_dataclass(hints[f.name]):
                walk(hints[f.name])

    walk(schema_mod.Config)


def test_int_accepted_for_float_and_converted():
    cfg = config_from_dict({"noise": {"range_std_m": 1, "control_std": [1, 2]}})
    assert cfg.noise.range_std_m == 1.0 and type(cfg.noise.range_std_m) is float
    assert cfg.noise.control_std == (1.0, 2.0)
    assert all(type(v) is float for v in cfg.noise.control_std)


def test_integral_float_accepted_for_int():
    cfg = config_from_dict({"filter": {"capacity": 64.0}})
    assert cfg.filter.capacity == 64 and type(cfg.filter.capacity) is int


def test_optional_accepts_null_and_value():
    cfg = config_from_dict({"data": {"max_time_s": None}, "filter": {"max_obs": 7}})
    assert cfg.data.max_time_s is None and cfg.filter.max_obs == 7
    cfg = config_from_dict({"data": {"max_time_s": 30}})
    assert cfg.data.max_time_s == 30.0


def test_empty_tuple_allowed_only_where_default_is_empty():
    assert config_from_dict({"train": {"train_data": []}}).train.train_data == ()
    assert config_from_dict({"train": {"train_data": ["sim", "carpark"]}}).train.train_data == ("sim", "carpark")
    msg = error_of(config_from_dict, {"noise": {"control_std": []}})
    assert "noise.control_std" in msg and "at least 1" in msg


# --------------------------------------------------------------------------- unknown keys


def test_unknown_nested_key_suggests_closest(tmp_path):
    path = write(
        tmp_path / "x.yaml",
        """
        noise:
          rang_std_m: 0.1
    """,
    )
    msg = error_of(load_config, path)
    assert msg == f"{os.path.normpath(path)}: unknown key 'noise.rang_std_m' (did you mean 'noise.range_std_m'?)"


def test_unknown_top_level_key_suggests_closest():
    msg = error_of(config_from_dict, {"nosie": {"range_std_m": 0.1}}, "configs/x.yaml")
    assert msg == "configs/x.yaml: unknown key 'nosie' (did you mean 'noise'?)"


def test_misplaced_key_suggests_dotted_key_elsewhere():
    msg = error_of(config_from_dict, {"gate": 3.0})
    assert msg == "<dict>: unknown key 'gate' (did you mean 'assoc.gate'?)"
    msg = error_of(config_from_dict, {"range_std_m": 0.1})
    assert msg == "<dict>: unknown key 'range_std_m' (did you mean 'sim.range_std_m' or 'noise.range_std_m'?)"


def test_unknown_key_without_close_match_lists_valid_keys():
    msg = error_of(config_from_dict, {"assoc": {"zzzzzzzz": 1}})
    assert "unknown key 'assoc.zzzzzzzz'" in msg and "valid keys here: mode, gate" in msg


def test_base_key_not_accepted_in_plain_dict():
    assert "unknown key 'base'" in error_of(config_from_dict, {"base": "x.yaml"})


# --------------------------------------------------------------------------- wrong types


def test_string_for_float():
    msg = error_of(config_from_dict, {"noise": {"range_std_m": "abc"}}, "configs/x.yaml")
    assert msg == "configs/x.yaml: noise.range_std_m = 'abc': expected float, got str"


def test_float_for_int_rejected():
    msg = error_of(config_from_dict, {"filter": {"capacity": 2.5}})
    assert "filter.capacity = 2.5" in msg and "expected int" in msg and "non-integral" in msg


def test_optional_int_message_mentions_null():
    msg = error_of(config_from_dict, {"filter": {"max_obs": "many"}})
    assert msg == "<dict>: filter.max_obs = 'many': expected int or null, got str"


@pytest.mark.parametrize("key,section", [("duration_s", "sim"), ("capacity", "filter")])
def test_bool_for_number_rejected(key, section):
    msg = error_of(config_from_dict, {section: {key: True}})
    assert f"{section}.{key} = true" in msg and "got bool" in msg


def test_int_for_bool_rejected():
    msg = error_of(config_from_dict, {"net": {"motion": 1}})
    assert msg == "<dict>: net.motion = 1: expected bool, got int"


def test_number_for_string_rejected():
    msg = error_of(config_from_dict, {"name": 3})
    assert msg == "<dict>: name = 3: expected str, got int"


def test_fixed_length_tuple_wrong_length():
    msg = error_of(config_from_dict, {"noise": {"init_std": [0.1, 0.1]}})
    assert msg == "<dict>: noise.init_std = [0.1, 0.1]: expected list of 3 floats, got 2 element(s)"


def test_scalar_for_tuple_rejected():
    msg = error_of(config_from_dict, {"noise": {"control_std": 0.5}})
    assert "noise.control_std = 0.5" in msg and "expected list of floats, got float" in msg


def test_wrong_element_type_names_index():
    msg = error_of(config_from_dict, {"noise": {"control_std": [0.5, "x"]}})
    assert msg == "<dict>: noise.control_std[1] = 'x': expected float, got str"


def test_section_must_be_mapping():
    msg = error_of(config_from_dict, {"noise": 3})
    assert "noise = 3" in msg and "expected a mapping" in msg


def test_nan_rejected():
    msg = error_of(config_from_dict, {"sim": {"steer_bias_deg": float("nan")}})
    assert "sim.steer_bias_deg" in msg and "NaN" in msg


@pytest.mark.parametrize(
    "key, text",
    [
        ("noise.range_std_m", ".inf"),
        ("sim.steer_bias_deg", "-.inf"),
        ("data.max_time_s", ".inf"),
        ("noise.control_std", "[0.7, .inf]"),
    ],
)
def test_infinity_rejected(key, text):
    """An infinite float passes > 0 but breaks the run deep inside, far from the key."""
    msg = error_of(load_config, None, [f"{key}={text}"])
    assert key in msg and "expected a finite float, got" in msg and "inf" in msg


def test_a_key_given_twice_in_a_file_is_refused(tmp_path):
    """Plain YAML keeps the last of two equal keys; a second section would replace the first whole."""
    path = write(
        tmp_path / "d.yaml",
        "data:\n  spec: carpark\n  max_time_s: 50\nnoise:\n  range_std_m: 0.1\ndata:\n  pole_radius_m: 0.1\n",
    )
    msg = error_of(load_config, path)
    assert str(path) in msg and "the key 'data' is given twice (line 6)" in msg
    path = write(tmp_path / "n.yaml", "noise:\n  range_std_m: 0.1\n  range_std_m: 0.5\n")
    assert "the key 'range_std_m' is given twice (line 3)" in error_of(load_config, path)
    # a YAML merge ('<<: *anchor') and a key that overrides a merged one are not duplicates
    path = write(tmp_path / "m.yaml", "sim: &s {duration_s: 30.0, seed: 3}\nnoise:\n  range_std_m: 0.2\n")
    assert load_config(path).sim.seed == 3
    from dslam.config.loader import parse_yaml_value

    assert parse_yaml_value("a: &x {p: 1, q: 2}\nb:\n  <<: *x\n  q: 3\n") == {
        "a": {"p": 1, "q": 2},
        "b": {"p": 1, "q": 3},
    }


def test_sections_check_their_fields_together(tmp_path):
    for sec in ("sensor", "sim"):
        msg = error_of(load_config, None, [f"{sec}.range_min_m=40"])
        assert f"{sec}.range_min_m = 40.0 must be below {sec}.range_max_m = 30.0" in msg
        for sets in (
            [f"{sec}.range_min_m=40", f"{sec}.range_max_m=50"],
            [f"{sec}.range_max_m=50", f"{sec}.range_min_m=40"],
        ):
            assert getattr(load_config(None, sets), sec).range_min_m == 40  # both changed, in either order
        assert "must be below" in error_of(replace_path, Config(), f"{sec}.range_max_m", 0.5)
    # ... and across a base: chain (the base raises the limit, the child the minimum)
    d = tmp_path / "chain"
    write(d / "base.yaml", "sensor:\n  range_max_m: 100\n")
    child = write(d / "child.yaml", "base: base.yaml\nsensor:\n  range_min_m: 50\n")
    assert load_config(child).sensor.range_min_m == 50
    write(d / "bad.yaml", "base: base.yaml\nsensor:\n  range_min_m: 150\n")
    assert "sensor.range_min_m = 150.0 must be below sensor.range_max_m = 100.0" in error_of(
        load_config, str(d / "bad.yaml")
    )
    assert "data.min_intensity = 0: must be > 0" in error_of(load_config, None, ["data.min_intensity=0"])


def test_yaml_exponent_without_dot_is_a_float(tmp_path):
    """Plain PyYAML reads '1e-3' as a string; the loader reads it as a float."""
    path = write(tmp_path / "x.yaml", "train:\n  lr: 1e-3\n  lr_decay: 5E-1\n")
    cfg = load_config(path)
    assert cfg.train.lr == pytest.approx(1e-3) and cfg.train.lr_decay == 0.5


# --------------------------------------------------------------------------- ranges / choices


def test_negative_noise_names_key_and_range(tmp_path):
    path = write(tmp_path / "configs" / "x.yaml", "noise:\n  range_std_m: -0.1\n")
    msg = error_of(load_config, path)
    assert msg == f"{os.path.normpath(path)}: noise.range_std_m = -0.1: must be > 0 (allowed range (0, inf))"


def test_zero_allowed_for_nonneg_but_not_positive():
    assert config_from_dict({"sim": {"range_std_m": 0.0}}).sim.range_std_m == 0.0
    msg = error_of(config_from_dict, {"noise": {"bearing_std_deg": 0}})
    assert "noise.bearing_std_deg = 0: must be > 0" in msg


def test_nonneg_violation():
    msg = error_of(config_from_dict, {"loss": {"heading": -1}})
    assert msg == "<dict>: loss.heading = -1: must be >= 0 (allowed range [0, inf))"


def test_elementwise_tuple_bounds():
    msg = error_of(config_from_dict, {"noise": {"control_std": [0.5, -5]}})
    assert "noise.control_std = [0.5, -5]" in msg and "element 1" in msg and "must be > 0" in msg
    msg = error_of(config_from_dict, {"noise": {"init_std": [0.1, -0.1, 3]}})
    assert "noise.init_std" in msg and "must be >= 0" in msg


def test_choice_violation():
    msg = error_of(config_from_dict, {"assoc": {"mode": "foo"}}, "configs/x.yaml")
    assert msg == "configs/x.yaml: assoc.mode = 'foo': must be one of 'known', 'nn', 'jcbb'"


@pytest.mark.parametrize(
    "section,key,value,interval",
    [
        ("sim", "fov_deg", 400, "[0.0, 360.0]"),
        ("sim", "fov_deg", -1, "[0.0, 360.0]"),
        ("filter", "capacity", 0, "[1, 4096]"),
        ("train", "train_fraction", 1.5, "[0.0, 1.0]"),
    ],
)
def test_range_violation(section, key, value, interval):
    msg = error_of(config_from_dict, {section: {key: value}})
    assert msg == f"<dict>: {section}.{key} = {value!r}: out of range (allowed range {interval})"


def test_range_bounds_are_inclusive():
    cfg = config_from_dict({"sim": {"fov_deg": 360}, "filter": {"capacity": 1}})
    assert cfg.sim.fov_deg == 360.0 and cfg.filter.capacity == 1


def test_optional_with_bounds_skips_null_but_checks_value():
    assert config_from_dict({"assoc": {"outlier_gate": None}}).assoc.outlier_gate is None
    msg = error_of(config_from_dict, {"assoc": {"outlier_gate": -3}})
    assert "assoc.outlier_gate = -3: must be > 0" in msg


# --------------------------------------------------------------------------- files / inheritance


def test_child_overrides_parent_deep_merge(tmp_path):
    write(
        tmp_path / "base.yaml",
        """
        name: parent
        noise:
          range_std_m: 0.3
          bearing_std_deg: 2.0
        assoc:
          mode: known
    """,
    )
    child = write(
        tmp_path / "child.yaml",
        """
        base: base.yaml
        name: child
        noise:
          range_std_m: 0.5
    """,
    )
    cfg = load_config(child)
    assert cfg.name == "child"
    assert cfg.noise.range_std_m == 0.5  # child wins
    assert cfg.noise.bearing_std_deg == 2.0  # sibling kept from parent (deep merge)
    assert cfg.assoc.mode == "known"  # untouched section inherited
    assert cfg.filter == Config().filter  # defaults elsewhere


def test_base_relative_to_including_file_across_dirs(tmp_path):
    write(tmp_path / "configs" / "common" / "root.yaml", "sim:\n  seed: 7\n")
    write(tmp_path / "configs" / "common" / "mid.yaml", "base: root.yaml\nsim:\n  duration_s: 10\n")
    leaf = write(tmp_path / "configs" / "exp" / "deep" / "leaf.yaml", "defaults: ../../common/mid.yaml\nname: leaf\n")
    cfg = load_config(leaf)
    assert (cfg.sim.seed, cfg.sim.duration_s, cfg.name) == (7, 10.0, "leaf")


def test_list_of_bases_applied_in_order(tmp_path):
    write(tmp_path / "a.yaml", "name: a\nsim:\n  seed: 1\n  duration_s: 5\n")
    write(tmp_path / "b.yaml", "name: b\nsim:\n  seed: 2\n")
    child = write(tmp_path / "c.yaml", "base: [a.yaml, b.yaml]\nsim:\n  speed_mps: 1.5\n")
    cfg = load_config(child)
    assert cfg.name == "b" and cfg.sim.seed == 2  # later base wins
    assert cfg.sim.duration_s == 5.0 and cfg.sim.speed_mps == 1.5


def test_lists_are_replaced_not_merged(tmp_path):
    write(tmp_path / "a.yaml", "noise:\n  control_std: [1, 2, 3]\n")
    child = write(tmp_path / "b.yaml", "base: a.yaml\nnoise:\n  control_std: [4, 5]\n")
    assert load_config(child).noise.control_std == (4.0, 5.0)  # merged item by item: [4, 5, 3]


def test_inheritance_cycle_detected(tmp_path):
    write(tmp_path / "a.yaml", "base: b.yaml\n")
    write(tmp_path / "b.yaml", "base: sub/c.yaml\n")
    write(tmp_path / "sub" / "c.yaml", "base: ../a.yaml\n")
    msg = error_of(load_config, str(tmp_path / "a.yaml"))
    assert "inheritance cycle" in msg
    assert msg.count("a.yaml") >= 2 and "b.yaml" in msg and "c.yaml" in msg


def test_self_include_is_a_cycle(tmp_path):
    path = write(tmp_path / "a.yaml", "base: a.yaml\n")
    assert "inheritance cycle" in error_of(load_config, path)


def test_diamond_inheritance_is_not_a_cycle(tmp_path):
    write(tmp_path / "root.yaml", "sim:\n  seed: 3\n")
    write(tmp_path / "l.yaml", "base: root.yaml\nname: l\n")
    write(tmp_path / "r.yaml", "base: root.yaml\nassoc:\n  mode: known\n")
    top = write(tmp_path / "top.yaml", "base: [l.yaml, r.yaml]\n")
    cfg = load_config(top)
    assert (cfg.sim.seed, cfg.name, cfg.assoc.mode) == (3, "l", "known")


def test_error_in_base_names_the_base_file(tmp_path):
    base = write(tmp_path / "parent" / "base.yaml", "noise:\n  range_std_m: -1\n")
    child = write(tmp_path / "child.yaml", "base: parent/base.yaml\n")
    msg = error_of(load_config, child)
    assert msg.startswith(os.path.normpath(base) + ": noise.range_std_m = -1: must be > 0")


def test_missing_base_names_including_file(tmp_path):
    child = write(tmp_path / "child.yaml", "base: nope.yaml\n")
    msg = error_of(load_config, child)
    assert msg.startswith(os.path.normpath(child)) and "'nope.yaml' not found" in msg


def test_base_and_defaults_together_rejected(tmp_path):
    write(tmp_path / "a.yaml", "{}\n")
    child = write(tmp_path / "c.yaml", "base: a.yaml\ndefaults: a.yaml\n")
    assert "not both" in error_of(load_config, child)


def test_bad_base_type_rejected(tmp_path):
    child = write(tmp_path / "c.yaml", "base: 3\n")
    assert "expected a file name or a list of file names" in error_of(load_config, child)


def test_missing_file_invalid_yaml_and_non_mapping(tmp_path):
    assert "file not found" in error_of(load_config, str(tmp_path / "missing.yaml"))
    bad = write(tmp_path / "bad.yaml", "noise: [1, 2\n")
    assert error_of(load_config, bad).startswith(os.path.normpath(bad) + ": invalid YAML")
    lst = write(tmp_path / "list.yaml", "- 1\n- 2\n")
    assert "top level must be a mapping" in error_of(load_config, lst)


def test_an_empty_file_is_refused(tmp_path):
    # (it ran on the schema defaults and, without --out, overwrote the committed results/sim/)
    for body in ("", "# nothing\n", "{}\n"):
        p = write(tmp_path / "e.yaml", body)
        assert error_of(load_config, p).startswith(os.path.normpath(p) + ": the file is empty")


# --------------------------------------------------------------------------- overrides


def test_overrides_nested_list_null_and_choice():
    tree = {"noise": {"range_std_m": 0.3}, "data": {"max_time_s": 60}}
    out = apply_overrides(tree, ["noise.control_std=[0.5,5]", "assoc.mode=known", "data.max_time_s=null", "sim.seed=4"])
    assert out["noise"] == {"range_std_m": 0.3, "control_std": [0.5, 5]}
    assert out["assoc"] == {"mode": "known"} and out["data"] == {"max_time_s": None} and out["sim"]["seed"] == 4
    assert tree == {"noise": {"range_std_m": 0.3}, "data": {"max_time_s": 60}}  # input untouched


def test_load_config_with_overrides(tmp_path):
    path = write(tmp_path / "x.yaml", "noise:\n  range_std_m: 0.3\ndata:\n  max_time_s: 60\n")
    cfg = load_config(
        path,
        [
            "noise.control_std=[0.5,5]",
            "assoc.mode=known",
            "data.max_time_s=null",
            "noise.range_std_m=0.4",
            "noise.range_std_m = 0.6",
        ],
    )
    assert cfg.noise.control_std == (0.5, 5.0) and cfg.assoc.mode == "known"
    assert cfg.data.max_time_s is None
    assert cfg.noise.range_std_m == 0.6  # later override wins, spaces allowed


def test_overrides_without_file():
    cfg = load_config(None, ["name=run1", "train.lr=1e-3", "sensor.offset_x_m=-0.5"])
    assert (cfg.name, cfg.train.lr, cfg.sensor.offset_x_m) == ("run1", 0.001, -0.5)


def test_override_section_mapping_merges():
    cfg = load_config(None, ["noise={range_std_m: 0.2}", "noise={bearing_std_deg: 3}"])
    assert (cfg.noise.range_std_m, cfg.noise.bearing_std_deg) == (0.2, 3.0)


def test_override_unknown_key_names_command_line():
    msg = error_of(load_config, None, ["noise.rang_std_m=0.2"])
    assert msg == "--set noise.rang_std_m=0.2: unknown key 'noise.rang_std_m' (did you mean 'noise.range_std_m'?)"
    msg = error_of(apply_overrides, {}, ["nois.range_std_m=0.2"])
    assert msg == "--set nois.range_std_m=0.2: unknown key 'nois' (did you mean 'noise'?)"


def test_override_bad_value_names_command_line():
    msg = error_of(load_config, None, ["noise.range_std_m=-1"])
    assert msg.startswith("--set noise.range_std_m=-1: ") and "noise.range_std_m = -1: must be > 0" in msg
    msg = error_of(load_config, None, ["assoc.mode=foo"])
    assert msg == "--set assoc.mode=foo: assoc.mode = 'foo': must be one of 'known', 'nn', 'jcbb'"


def test_override_malformed():
    msg = error_of(apply_overrides, {}, ["noise.range_std_m"])
    assert msg.startswith("--set noise.range_std_m: expected KEY=VALUE")
    assert "malformed key" in error_of(apply_overrides, {}, ["=3"])
    assert "malformed key" in error_of(apply_overrides, {}, ["noise..range_std_m=3"])
    assert "not a section" in error_of(apply_overrides, {}, ["noise.range_std_m.x=3"])
    assert "cannot parse value" in error_of(apply_overrides, {}, ["noise.control_std=[1,"])


def test_override_value_with_equals_sign():
    assert load_config(None, ["name=a=b"]).name == "a=b"


# --------------------------------------------------------------------------- round trips, hash


def _non_default_config() -> Config:
    return config_from_dict(
        {
            "name": "exp",
            "data": {"spec": "carpark", "max_time_s": 12.5, "initial_heading_deg": -30},
            "noise": {"control_std": [0.5, 5], "pose_std": [0.01, 0.01, 0.2], "use_stream_cov": False},
            "assoc": {"mode": "known", "outlier_gate": 20},
            "filter": {"capacity": 64, "max_obs": 12, "dtype": "float32", "chunk": 100},
            "train": {"train_data": ["sim", "carpark"], "lr": 1e-4, "val_fraction": 0.2},
        }
    )


def test_round_trip_dict():
    for cfg in (Config(), _non_default_config()):
        d = config_to_dict(cfg)
        assert config_from_dict(d) == cfg
        json.dumps(d)  # plain, serialisable
    d = config_to_dict(_non_default_config())
    assert d["noise"]["control_std"] == [0.5, 5.0] and isinstance(d["train"]["train_data"], list)


def test_dump_load_round_trip(tmp_path):
    cfg = replace_path(_non_default_config(), "name", "1e3")  # a string YAML could misread as a number
    path = tmp_path / "out" / "config.yaml"
    dump_config(cfg, path)
    assert load_config(str(path)) == cfg
    assert config_hash(load_config(str(path))) == config_hash(cfg)
    assert not [p for p in os.listdir(path.parent) if p != "config.yaml"]  # no temp files left
    dump_config(Config(), path)  # overwrite atomically
    assert load_config(str(path)) == Config()


def test_hash_stable_and_sensitive():
    h = config_hash(Config())
    assert len(h) == 12 and int(h, 16) >= 0
    assert config_hash(Config()) == h
    assert config_hash(config_from_dict(config_to_dict(Config()))) == h
    # key order of the input does not matter
    d = config_to_dict(_non_default_config())
    reordered = {k: d[k] for k in reversed(list(d))}
    assert config_hash(config_from_dict(reordered)) == config_hash(_non_default_config())
    # int vs float spelling does not matter (validated to float)
    assert config_hash(load_config(None, ["noise.range_std_m=1"])) == config_hash(
        load_config(None, ["noise.range_std_m=1.0"])
    )
    # any single change changes the hash
    changed = {
        config_hash(replace_path(Config(), k, v))
        for k, v in [
            ("noise.range_std_m", 0.11),
            ("name", "other"),
            ("assoc.mode", "known"),
            ("filter.max_obs", 5),
            ("noise.control_std", (0.7, 7.0, 1.0)),
            ("net.motion", True),
        ]
    }
    assert h not in changed and len(changed) == 6


def test_hash_definition_is_sorted_canonical_json():
    """Pinned definition: sha256 of compact sorted-key JSON of config_to_dict, first 12 hex digits."""
    import hashlib

    cfg = _non_default_config()
    canonical = json.dumps(config_to_dict(cfg), sort_keys=True, separators=(",", ":"))
    assert config_hash(cfg) == hashlib.sha256(canonical.encode()).hexdigest()[:12]


def test_hash_is_independent_of_process_hash_seed():
    code = "from dslam.config import Config, config_hash; print(config_hash(Config()))"
    env = dict(os.environ, PYTHONHASHSEED="12345")
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
    )
    assert out.stdout.strip() == config_hash(Config())


# --------------------------------------------------------------------------- replace_path / flat_keys


def test_replace_path_returns_new_validated_config():
    base = Config()
    new = replace_path(base, "noise.range_std_m", 0.25)
    assert new.noise.range_std_m == 0.25 and base.noise.range_std_m == 0.10
    assert dataclasses.replace(new, noise=base.noise) == base
    assert replace_path(base, "noise.control_std", [1, 2]).noise.control_std == (1.0, 2.0)
    assert replace_path(base, "noise", NoiseConfig(range_std_m=0.5)).noise.range_std_m == 0.5


def test_replace_path_validates():
    msg = error_of(replace_path, Config(), "noise.range_std_m", -1.0)
    assert "noise.range_std_m = -1.0: must be > 0" in msg
    msg = error_of(replace_path, Config(), "noise.rang_std_m", 1.0)
    assert "unknown key 'noise.rang_std_m' (did you mean 'noise.range_std_m'?)" in msg
    assert "expected int" in error_of(replace_path, Config(), "filter.capacity", 2.5)


def test_flat_keys():
    flat = flat_keys(Config())
    assert flat["noise.range_std_m"] == 0.10
    assert flat["noise.control_std"] == (0.7, 7.0)
    assert flat["data.max_time_s"] is None
    assert "noise" not in flat  # leaves only
    # every flat key is addressable by replace_path and by --set, with the same value
    import yaml

    for key, value in flat.items():
        assert flat_keys(replace_path(Config(), key, value)) == flat
        text = yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()
        assert flat_keys(load_config(None, [f"{key}={text}"])) == flat, (key, text)
    n_leaves = sum(
        len(dataclasses.fields(getattr(Config(), f.name))) if dataclasses.is_dataclass(getattr(Config(), f.name)) else 1
        for f in dataclasses.fields(Config)
    )
    assert len(flat) == n_leaves


@dataclasses.dataclass(frozen=True)
class Inner:
    """A toy schema (module level so string annotations resolve)."""

    k: int = dataclasses.field(default=1, metadata={"range": (0, None)})
    opt: typing.Optional[tuple[float, float]] = None


@dataclasses.dataclass(frozen=True)
class Outer:
    inner: Inner = dataclasses.field(default_factory=Inner)
    tag: typing.Literal["a", "b"] = "a"


def test_loader_is_generic_over_schema():
    cfg = config_from_dict({"inner": {"k": 3, "opt": [1, 2]}, "tag": "b"}, schema=Outer)
    assert cfg == Outer(Inner(3, (1.0, 2.0)), "b")
    assert config_from_dict(config_to_dict(cfg), schema=Outer) == cfg
    assert "out of range (allowed range [0, inf))" in error_of(config_from_dict, {"inner": {"k": -1}}, schema=Outer)
    assert "inner.kk" in error_of(config_from_dict, {"inner": {"kk": 1}}, schema=Outer)
    assert apply_overrides({}, ["inner.opt=null"], schema=Outer) == {"inner": {"opt": None}}
    assert replace_path(cfg, "inner.k", 9).inner.k == 9
