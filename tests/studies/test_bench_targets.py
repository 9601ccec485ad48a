"""scripts/bench/bench.py judges each record by the targets of its own dataset (issue 28)."""

from conftest import load_script


def test_each_dataset_is_judged_by_its_own_targets():
    bench = load_script("bench/bench")
    assert set(bench.targets_for("utias/MRCLAM_Dataset1/Robot1")) == {
        "speedup_vs_tuned_numpy",
        "grad_over_forward",
        "compile_s",
    }
    assert set(bench.targets_for("carpark")) == {"forward_s", "speedup_vs_numpy", "compile_s"}
    assert set(bench.targets_for("victoria_park/full")) == {"forward_s", "compile_s"}
    assert set(bench.targets_for("victoria_park/noassoc")) == {"compile_s"}  # the 0.3 s is for known association
    assert set(bench.targets_for("sim")) == {"compile_s"}


def test_targets_met_reads_the_record():
    bench = load_script("bench/bench")
    record = {"dataset": "carpark", "forward_s": 0.0097, "speedup_vs_numpy": 124.0, "compile_s": 6.4}
    assert bench.targets_met(record) == {"forward_s": False, "speedup_vs_numpy": False, "compile_s": True}
    record.update(forward_s=0.005, speedup_vs_numpy=240.0)
    assert bench.targets_met(record) == {"forward_s": True, "speedup_vs_numpy": True, "compile_s": True}
    utias = {"dataset": "utias/MRCLAM_Dataset1/Robot1", "speedup_vs_tuned_numpy": None, "grad_over_forward": 2.5}
    utias["compile_s"] = 40.0
    assert bench.targets_met(utias) == {"speedup_vs_tuned_numpy": False, "grad_over_forward": True, "compile_s": False}
