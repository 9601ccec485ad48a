"""scripts/ablation.py: which untrained rows it adds."""

from __future__ import annotations

from conftest import load_script


def test_the_laser_stamps_row_follows_the_learned_config():
    """The car park's learned config shifts the laser stamps, so the ablation adds the untrained
    baseline with the same shift (the learned rows have it, the baseline does not); UTIAS has no
    laser stamps to shift, so no such row."""
    from dslam.config import load_config

    ab = load_script("ablation")
    off = load_config("configs/carpark_learned.yaml").data.laser_time_offset_s
    assert off != 0.0
    label, override = ab.stamps_row(ab.DATASETS["carpark"])
    assert override == f"data.laser_time_offset_s={off}" and f"{1000 * off:+g} ms" in label
    assert load_config(ab.DATASETS["carpark"]["baseline"]).data.laser_time_offset_s == 0.0
    assert ab.stamps_row(ab.DATASETS["utias"]) is None
