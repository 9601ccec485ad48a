"""Bad input fails before any work, naming the key / the step."""

import numpy as np
import pytest

from dslam.cli import main
from dslam.config import ConfigError, load_config
from dslam.data.sim import simulate
from dslam.data.stream import DataError, validate_steps
from dslam.experiments.run import execute
from helpers_sim import sim_config


def _write(tmp_path, text):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize(
    "text,needle",
    [
        ("noise:\n  rang_std_m: 0.1\n", "noise.rang_std_m"),
        ("noise:\n  range_std_m: fast\n", "noise.range_std_m"),
        ("filter:\n  capacity: 2.5\n", "filter.capacity"),
        ("noise:\n  range_std_m: -0.1\n", "noise.range_std_m"),
        ("noise:\n  control_std: [0.7, -7]\n", "noise.control_std"),
    ],
)
def test_bad_config_fails_before_running_naming_the_key(tmp_path, capsys, text, needle):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
        load_config(path)
    out = tmp_path / "out"
    rc = main(["run", path, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err
    assert not out.exists()  # nothing ran, nothing written


@pytest.mark.parametrize(
    "sets, needle",
    [
        (
            ["motion.model=se2"],
            "sim.control_std = [0.1, 1.0] has 2 entries; noise.control_std = [0.1, 1.0] has 2 "
            "entries: motion.model 'se2' needs 3",
        ),
        (
            ["motion.model=se2", "sim.control_std=[0.1, 0.1, 1.0]"],
            "noise.control_std = [0.1, 1.0] has 2 entries: motion.model 'se2' needs 3",
        ),
    ],
)
def test_controls_of_the_wrong_length_for_the_motion_model_are_a_config_error(
    tmp_path, capsys, sets, needle, monkeypatch
):
    # refused when the config is loaded (naming the file), not after the data
    import dslam.experiments.run as run_mod

    monkeypatch.setattr(run_mod, "load_data", lambda *a, **k: pytest.fail("the data were loaded"))
    rc = main(["run", "configs/sim.yaml", "--out", str(tmp_path / "o"), *[x for s in sets for x in ("--set", s)]])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "configs/sim.yaml: " in err


def test_unknown_set_override_names_the_key(capsys):
    rc = main(["run", "configs/sim.yaml", "--set", "assoc.gatee=3"])
    assert rc == 2 and "assoc.gatee" in capsys.readouterr().err


@pytest.mark.parametrize("field,index", [("u", 17), ("z", 40), ("dt", 3)])
def test_nan_in_inputs_rejected_with_step_index(field, index):
    seq = simulate(sim_config(duration=5.0))
    arr = getattr(seq.steps, field).copy()
    arr[index] = np.nan
    steps = seq.steps._replace(**{field: arr})
    with pytest.raises(DataError, match=rf"'{field}'.*step {index}\b"):
        validate_steps(steps)
    seq.steps = steps
    with pytest.raises(DataError, match=rf"step {index}\b"):
        execute(sim_config(duration=5.0), seq)


def test_negative_dt_rejected():
    seq = simulate(sim_config(duration=3.0))
    dt = seq.steps.dt.copy()
    dt[5] = -0.1
    with pytest.raises(DataError, match="step 5"):
        validate_steps(seq.steps._replace(dt=dt))


def test_gate_order_checked(tmp_path, capsys):
    path = _write(tmp_path, "assoc:\n  gate: 50\n  new_gate: 10\n")
    rc = main(["run", path, "--out", str(tmp_path / "o"), "--set", "sim.duration_s=2"])
    assert rc == 2 and "assoc.new_gate" in capsys.readouterr().err
