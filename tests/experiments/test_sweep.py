"""Sweep files: validation errors, grid/random expansion, index syntax, grouping, tables (no filter runs)."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import pytest

from dslam.config import ConfigError, load_config
from dslam.experiments import sweep as sw

ROOT = Path(__file__).resolve().parents[2]
SIM = ROOT / "configs" / "sim.yaml"


def write_sweep(tmp_path, body: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(f"base: {SIM}\n" + textwrap.dedent(body))
    return p


def error_of(tmp_path, body: str) -> str:
    with pytest.raises(ConfigError) as info:
        sw.expand(sw.load_sweep(write_sweep(tmp_path, body)))
    return str(info.value)


# --------------------------------------------------------------------------- validation


def test_unknown_top_level_key_is_named_with_a_suggestion(tmp_path):
    msg = error_of(
        tmp_path,
        """
        parms:
          noise.range_std_m: [0.1]
    """,
    )
    assert "unknown key 'parms'" in msg and "did you mean 'params'" in msg and "s.yaml" in msg


def test_unknown_param_key_is_named(tmp_path):
    msg = error_of(
        tmp_path,
        """
        params:
          noise.rang_std_m: [0.1, 0.2]
    """,
    )
    assert "unknown config key 'noise.rang_std_m'" in msg and "noise.range_std_m" in msg


def test_section_and_unsweepable_keys(tmp_path):
    assert "is a section" in error_of(tmp_path, "params:\n  noise: [1]\n")
    assert "cannot be swept" in error_of(tmp_path, "params:\n  output.root: [a, b]\n")


@pytest.mark.parametrize(
    "body, expect",
    [
        (
            "method: random\nnum_points: 3\nparams:\n  noise.range_std_m: {gaussian: [0, 1]}\n",
            "unknown distribution 'gaussian'",
        ),
        ("method: random\nnum_points: 3\nparams:\n  noise.range_std_m: {uniform: [1]}\n", "needs [lo, hi]"),
        ("method: random\nnum_points: 3\nparams:\n  noise.range_std_m: {uniform: [2, 1]}\n", "lo <= hi"),
        ("method: random\nnum_points: 3\nparams:\n  noise.range_std_m: {loguniform: [0, 1]}\n", "lo > 0"),
        ("method: random\nnum_points: 3\nparams:\n  filter.capacity: {int: [1.5, 9]}\n", "integer bounds"),
        ("params:\n  noise.range_std_m: {uniform: [0.1, 1]}\n", "is for method: random"),
        (
            "method: random\nnum_points: 3\nparams:\n  noise.range_std_m: {linspace: [0.1, 1, 3]}\n",
            "is for method: grid",
        ),
        ("params:\n  noise.range_std_m: {logspace: [0, 1, 3]}\n", "logspace needs lo > 0"),
        ("params:\n  noise.range_std_m: []\n", "empty list"),
        ("params:\n  noise.range_std_m: 0.1\n", "expected a list of values"),
        ("method: random\nparams:\n  noise.range_std_m: {uniform: [0.1, 1]}\n", "num_points"),
        ("num_points: 4\nparams:\n  noise.range_std_m: [0.1]\n", "only method: random"),
        ("method: bayes\nparams:\n  noise.range_std_m: [0.1]\n", "must be one of grid, random"),
        ("params: {}\n", "at least one key"),
        (
            "metrics: [landmark_rmsee_m]\nparams:\n  noise.range_std_m: [0.1]\n",
            "unknown summary key 'landmark_rmsee_m'",
        ),
        ("metrics: [{ate_rmse_m: lowest}]\nparams:\n  noise.range_std_m: [0.1]\n", "min or max"),
        ("seeds: [0, 0]\nparams:\n  noise.range_std_m: [0.1]\n", "repeated seed"),
        ("data: carpark\nseeds: [0, 1]\nparams:\n  noise.range_std_m: [0.1]\n", "only the simulator"),
        ("params:\n  noise.control_std: [[0.1, 1]]\n  noise.control_std[1]: [1, 2]\n", "set the same value"),
        ("params:\n  noise.control_std[2]: [1, 2]\n", "out of range"),
        ("params:\n  noise.range_std_m[0]: [1, 2]\n", "not a list-valued key"),
        ("name: a/b\nparams:\n  noise.range_std_m: [0.1]\n", "folder name"),
        (
            "set: [noise.range_std_mm=1]\nparams:\n  noise.range_std_m: [0.1]\n",
            "s.yaml: set: noise.range_std_mm=1: unknown",
        ),
    ],
)
def test_bad_sweep_files(tmp_path, body, expect):
    assert expect in error_of(tmp_path, body)


def test_every_point_is_validated_before_running(tmp_path):
    msg = error_of(
        tmp_path,
        """
        params:
          noise.range_std_m: [0.1, -0.5]
          assoc.gate: [3.0, 5.99]
    """,
    )
    assert "point 2" in msg and "noise.range_std_m=-0.5" in msg and "must be > 0" in msg
    msg = error_of(tmp_path, "params:\n  filter.capacity: [8, 2.5]\n")
    assert "point 1" in msg and "filter.capacity" in msg


def test_missing_base_and_file(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("base: nope.yaml\nparams:\n  noise.range_std_m: [0.1]\n")
    with pytest.raises(ConfigError, match="base config 'nope.yaml' not found"):
        sw.load_sweep(p)
    with pytest.raises(ConfigError, match="sweep file not found"):
        sw.load_sweep(tmp_path / "absent.yaml")


# --------------------------------------------------------------------------- expansion


def test_grid_expansion_order_and_overrides(tmp_path):
    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        name: g
        set: [sim.duration_s=20]
        params:
          noise.range_std_m: [0.05, 0.1]
          assoc.gate: {linspace: [4.0, 6.0, 3]}
    """,
        ),
        overrides=["noise.bearing_std_deg=2.0"],
        data="sim",
    )
    pts = sw.expand(spec)
    assert len(pts) == 6
    assert [p.values["noise.range_std_m"] for p in pts] == [0.05] * 3 + [0.1] * 3
    assert [p.values["assoc.gate"] for p in pts] == [4.0, 5.0, 6.0] * 2
    assert all(p.cfg.sim.duration_s == 20 and p.cfg.noise.bearing_std_deg == 2.0 for p in pts)
    assert pts[4].cfg.noise.range_std_m == 0.1 and pts[4].cfg.assoc.gate == 5.0
    assert [p.index for p in pts] == list(range(6))
    base = load_config(SIM, ["sim.duration_s=20", "noise.bearing_std_deg=2.0"])
    assert spec.base_cfg == base


def test_linspace_logspace_values(tmp_path):
    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        params:
          noise.control_std[1]: {logspace: [2.0, 20.0, 4]}
          noise.range_std_m: {linspace: [0.1, 0.3, 3]}
    """,
        )
    )
    p_log, p_lin = spec.params
    assert p_log.values == (2.0, 4.30887, 9.28318, 20.0) and p_log.log
    assert p_lin.values == (0.1, 0.2, 0.3) and not p_lin.log
    assert sw._log_spaced([0.05, 0.1, 0.2]) and not sw._log_spaced([1, 2, 3]) and not sw._log_spaced([-1, 1, 10])


def test_index_syntax_and_whole_tuples(tmp_path):
    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        params:
          noise.control_std[1]: [0.5, 2.0]
          noise.init_std[0]: [0.1]
          noise.init_std[2]: [3.0]
    """,
        )
    )
    pts = sw.expand(spec)
    base = spec.base_cfg.noise
    assert [p.cfg.noise.control_std for p in pts] == [(base.control_std[0], 0.5), (base.control_std[0], 2.0)]
    assert pts[0].cfg.noise.init_std == (0.1, base.init_std[1], 3.0)
    assert all(sw.Param is type(q) and q.numeric for q in spec.params)

    spec = sw.load_sweep(write_sweep(tmp_path, "params:\n  noise.control_std: [[0.5, 5], [1, 10]]\n"))
    pts = sw.expand(spec)
    assert [p.cfg.noise.control_std for p in pts] == [(0.5, 5.0), (1.0, 10.0)]
    assert pts[1].cells == ("1;10",)
    assert sw.parse_key("noise.control_std[-1]", spec.base_cfg, "x") == ("noise.control_std", 1)


def test_random_sampling_is_seeded_and_in_range(tmp_path):
    body = """
        method: random
        num_points: 20
        seed: {seed}
        params:
          noise.range_std_m: {{loguniform: [0.01, 1.0]}}
          noise.bearing_std_deg: {{uniform: [0.5, 2.0]}}
          filter.capacity: {{int: [16, 20]}}
          assoc.mode: {{choice: [nn, known]}}
    """
    a = sw.expand(sw.load_sweep(write_sweep(tmp_path, body.format(seed=3), "a.yaml")))
    b = sw.expand(sw.load_sweep(write_sweep(tmp_path, body.format(seed=3), "b.yaml")))
    c = sw.expand(sw.load_sweep(write_sweep(tmp_path, body.format(seed=4), "c.yaml")))
    assert [p.values for p in a] == [p.values for p in b]
    assert [p.values for p in a] != [p.values for p in c]
    for p in a:
        v = p.values
        assert 0.01 <= v["noise.range_std_m"] <= 1.0 and 0.5 <= v["noise.bearing_std_deg"] <= 2.0
        assert isinstance(v["filter.capacity"], int) and 16 <= v["filter.capacity"] <= 20
        assert v["assoc.mode"] in ("nn", "known")
        assert p.cfg.filter.capacity == v["filter.capacity"]
    assert len({p.values["filter.capacity"] for p in a}) > 1
    spec = sw.load_sweep(write_sweep(tmp_path, body.format(seed=3), "a.yaml"))
    assert [p.log for p in spec.params] == [True, False, False, False]


def test_seeds_cross_every_point(tmp_path):
    spec = sw.load_sweep(write_sweep(tmp_path, "seeds: [0, 7]\nparams:\n  noise.range_std_m: [0.1, 0.2]\n"))
    pts = sw.expand(spec)
    assert [(p.values["noise.range_std_m"], p.values["sim.seed"]) for p in pts] == [
        (0.1, 0),
        (0.1, 7),
        (0.2, 0),
        (0.2, 7),
    ]
    assert [p.cfg.sim.seed for p in pts] == [0, 7, 0, 7]
    assert spec.keys == ["noise.range_std_m", "sim.seed"]


def test_grouping_numeric_vs_structural(tmp_path):
    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        params:
          noise.range_std_m: [0.1, 0.2]
          noise.control_std[0]: [0.1, 0.3]
          assoc.gate: [5.99]
          assoc.outlier_gate: [null, 9.0]
    """,
        )
    )
    groups = sw.group_points(sw.expand(spec))
    assert list(groups) == [""] and len(groups[""]) == 8

    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        seeds: [0, 1]
        params:
          filter.capacity: [16, 32]
          noise.range_std_m: [0.1, 0.2]
          assoc.mode: [nn]
    """,
        )
    )
    groups = sw.group_points(sw.expand(spec))
    assert list(groups) == [f"filter.capacity={c},assoc.mode=nn,sim.seed={s}" for c in (16, 32) for s in (0, 1)]
    assert all(len(g) == 2 for g in groups.values())
    assert {p.values["noise.range_std_m"] for p in groups["filter.capacity=16,assoc.mode=nn,sim.seed=1"]} == {0.1, 0.2}
    assert not spec.training

    # deferred initialisation is static structure (a group per value; None reads "null")
    spec = sw.load_sweep(
        write_sweep(tmp_path, "params:\n  assoc.defer_new: [null, 1.0]\n  noise.range_std_m: [0.1, 0.2]\n")
    )
    groups = sw.group_points(sw.expand(spec))
    assert list(groups) == ["assoc.defer_new=null", "assoc.defer_new=1.0"] and all(len(g) == 2 for g in groups.values())

    spec = sw.load_sweep(write_sweep(tmp_path, "params:\n  train.lr: [0.01, 0.001]\n  net.width: [8]\n"))
    assert spec.training and all(p.training for p in sw.expand(spec))


def test_numeric_keys_exist_in_the_schema():
    from dslam.config import flat_keys
    from dslam.experiments.batch import NUMERIC_KEYS

    assert NUMERIC_KEYS <= set(flat_keys(load_config(None)))


# --------------------------------------------------------------------------- tables


def test_format_value_round_trips():
    assert sw.format_value(0.1) == "0.1" and float(sw.format_value(1 / 3)) == 1 / 3
    assert sw.format_value([0.5, 5]) == "0.5;5" and sw.format_value((1.0, 2.0)) == "1.0;2.0"
    assert sw.format_value(None) == "" and sw.format_value(float("nan")) == ""
    assert sw.format_value(True) == "true" and sw.format_value("nn") == "nn"
    assert sw._cell_value("0.5;5") == [0.5, 5] and sw._cell_value("") is None


def test_best_points_skips_missing_and_honours_direction(tmp_path):
    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        seeds: [0, 1]
        metrics: [landmark_rmse_m, {nees_inside: max}, landmarks_matched]
        params:
          noise.range_std_m: [0.1, 0.2]
    """,
        )
    )
    rows = [
        {
            "point": "0",
            "group": "sim.seed=0",
            "status": "ok",
            "noise.range_std_m": "0.1",
            "sim.seed": "0",
            "landmark_rmse_m": "",
            "nees_inside": "0.5",
            "landmarks_matched": "10",
        },
        {
            "point": "1",
            "group": "sim.seed=1",
            "status": "ok",
            "noise.range_std_m": "0.1",
            "sim.seed": "1",
            "landmark_rmse_m": "0.3",
            "nees_inside": "0.9",
            "landmarks_matched": "12",
        },
        {
            "point": "2",
            "group": "sim.seed=0",
            "status": "ok",
            "noise.range_std_m": "0.2",
            "sim.seed": "0",
            "landmark_rmse_m": "0.2",
            "nees_inside": "0.9",
            "landmarks_matched": "12",
        },
        {
            "point": "3",
            "group": "sim.seed=1",
            "status": "nonfinite at step 3",
            "noise.range_std_m": "0.2",
            "sim.seed": "1",
            "landmark_rmse_m": "0.01",
        },
    ]
    best = sw.best_points(spec, rows)["metrics"]
    assert best["landmark_rmse_m"]["point"] == 2 and best["landmark_rmse_m"]["evaluated"] == 2
    assert best["landmark_rmse_m"]["values"] == {"noise.range_std_m": 0.2, "sim.seed": 0}
    assert best["nees_inside"]["direction"] == "max" and best["nees_inside"]["point"] == 1  # ties: lowest index
    assert best["landmarks_matched"]["direction"] == "max"
    # mean over seeds: only combinations with every seed evaluated
    assert best["nees_inside"]["mean_over_seeds"]["values"] == {"noise.range_std_m": 0.1}
    assert "mean_over_seeds" not in best["landmark_rmse_m"]
    empty = sw.best_points(spec, [dict(r, landmark_rmse_m="") for r in rows])["metrics"]["landmark_rmse_m"]
    assert empty["point"] is None and empty["value"] is None
    # a combination drawn twice (random sweeps) still counts, one value a seed; one seed missing: out
    twice = [
        {
            "point": str(i),
            "group": f"sim.seed={sd}",
            "status": "ok",
            "noise.range_std_m": r,
            "sim.seed": str(sd),
            "landmark_rmse_m": str(v),
        }
        for i, (r, sd, v) in enumerate(
            [
                ("0.1", 0, 1.0),
                ("0.1", 1, 1.2),
                ("0.1", 0, 1.0),
                ("0.1", 1, 1.2),
                ("0.2", 0, 5.0),
                ("0.2", 1, 5.0),
                ("0.3", 0, 0.5),
            ]
        )
    ]
    m = sw.best_points(spec, twice)["metrics"]["landmark_rmse_m"]["mean_over_seeds"]
    assert m["values"] == {"noise.range_std_m": 0.1} and m["value"] == pytest.approx(1.1)


def test_best_points_skips_an_aligned_metric_of_a_degenerate_match(tmp_path):
    # 2 of 15 landmarks matched (13 spurious): aligning two points fits them, the 0.003 m is no
    # result; a points.csv written before the metric itself refused such a match is screened too.
    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        metrics: [landmark_aligned_rmse_m, landmark_rmse_m]
        params:
          noise.range_std_m: [0.1, 0.2, 0.4]
    """,
        )
    )
    row = {"group": "", "status": "ok", "landmarks_true": "15", "landmarks_estimated": "15"}
    rows = [
        dict(
            row,
            point="0",
            **{
                "noise.range_std_m": "0.1",
                "landmark_aligned_rmse_m": "0.003",
                "landmark_rmse_m": "0.2",
                "landmarks_matched": "2",
            },
        ),
        dict(
            row,
            point="1",
            **{
                "noise.range_std_m": "0.2",
                "landmark_aligned_rmse_m": "0.05",
                "landmark_rmse_m": "0.3",
                "landmarks_matched": "15",
            },
        ),
        dict(
            row,
            point="2",
            **{
                "noise.range_std_m": "0.4",
                "landmark_aligned_rmse_m": "",
                "landmark_rmse_m": "0.4",
                "landmarks_matched": "1",
            },
        ),
    ]
    best = sw.best_points(spec, rows)["metrics"]
    assert best["landmark_aligned_rmse_m"]["point"] == 1 and best["landmark_aligned_rmse_m"]["undefined"] == 2
    assert best["landmark_rmse_m"]["point"] == 0 and "undefined" not in best["landmark_rmse_m"]


def test_points_csv_columns_and_atomic_rewrite(tmp_path):
    spec = sw.load_sweep(write_sweep(tmp_path, "params:\n  noise.control_std[1]: [1.0]\n"))
    rows = [
        {
            "point": "1",
            "group": "",
            "status": "ok",
            "config_hash": "h",
            "noise.control_std[1]": "2.0",
            "zeta": "1",
            "ate_rmse_m": "0.2",
            "dataset": "sim",
        },
        {
            "point": "0",
            "group": "",
            "status": "ok",
            "config_hash": "h",
            "noise.control_std[1]": "1.0",
            "landmark_rmse_m": "0.1",
            "dataset": "sim",
        },
    ]
    path = tmp_path / "out" / "points.csv"
    sw.write_points_csv(path, spec, rows)
    cols, back = sw.read_points_csv(path)
    assert cols == [
        "point",
        "group",
        "status",
        "config_hash",
        "noise.control_std[1]",
        "landmark_rmse_m",
        "ate_rmse_m",
        "dataset",
        "zeta",
    ]
    assert [r["point"] for r in back] == ["0", "1"] and back[0]["ate_rmse_m"] == ""
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]
    # a rewrite that fails at the last moment leaves the old file whole and no temp file
    old = path.read_bytes()
    import dslam.io

    def fail(*a):
        raise OSError("disk full")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dslam.io.os, "replace", fail)
        with pytest.raises(OSError, match="disk full"):
            sw.write_points_csv(path, spec, rows[:1])
    assert path.read_bytes() == old and sorted(p.name for p in path.parent.iterdir()) == ["points.csv"]


def test_progress_line():
    import io

    buf = io.StringIO()
    bar = sw.Progress(256, 0, stream=buf)
    bar.t0 -= 10.0
    bar.update(64)
    line = buf.getvalue().strip()
    assert line.startswith("[sweep] 64/256 points   25%  ETA 0:00:")
    assert math.isclose(int(line.rsplit(":", 1)[1]), 30, abs_tol=1)
    bar.update(256)
    assert "256/256 points  100%  done in" in buf.getvalue()


def test_example_sweep_files_are_valid():
    for name in ("sim_noise", "carpark_noise", "utias_noise", "lr_width"):
        spec = sw.load_sweep(ROOT / "configs" / "sweeps" / f"{name}.yaml")
        pts = sw.expand(spec)
        assert spec.name == name and pts
    spec = sw.load_sweep(ROOT / "configs" / "sweeps" / "lr_width.yaml")
    assert spec.training
    spec = sw.load_sweep(ROOT / "configs" / "sweeps" / "carpark_noise.yaml")
    assert list(sw.group_points(sw.expand(spec))) == [""]
