"""The learned Victoria Park config: trained without the batch reference, and able to run
without association (the reference is for evaluation only)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dslam.config import load_config
from test_data_victoria import full_lines, write, write_reference

CONFIG = "configs/victoria_park_learned.yaml"


def test_learned_config_trains_on_the_innovation_likelihood_alone():
    cfg = load_config(CONFIG)
    assert cfg.loss.innovation_nll > 0
    assert cfg.loss.pose == cfg.loss.heading == cfg.loss.landmark == cfg.loss.nll == 0.0
    assert cfg.train.train_fraction + cfg.train.val_fraction <= 1.0 and cfg.train.val_fraction > 0
    assert not cfg.train.val_data and cfg.net.learn_noise
    # room for the 151 landmarks and spurious ones when the association is not known
    assert cfg.filter.capacity >= 151 + 40
    for mode in ("nn", "known"):
        load_config(CONFIG, [f"assoc.mode={mode}"])


class _Poison:
    """A stand-in for seq.reference that fails the test the moment anything reads it."""

    def __getattr__(self, name):
        raise AssertionError(f"training read seq.reference.{name}: the batch reference must not enter training")

    def __len__(self):
        raise AssertionError("training read seq.reference")


@pytest.mark.slow  # fast tier, cold compilation cache: 10-25 s
def test_training_never_reads_the_reference(tmp_data_root, tmp_path):
    """Train the learned config (shrunk) on a small graph whose reference is a poison: any
    read of it, in training or in validation, fails the test."""
    from dslam.learn.train import load_spec, train

    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    write_reference(tmp_data_root)
    cfg = load_config(
        CONFIG,
        [
            "filter.capacity=4",
            "train.window=2",
            "train.epochs=2",
            "output.plots=false",
            "train.train_fraction=0.5",
            "train.val_fraction=0.5",
        ],
    )
    seq = load_spec(cfg, "victoria_park/full")
    assert seq.reference is not None  # the loader read it; training gets a poisoned one
    a = train(
        cfg, out_dir=tmp_path / "a", log=lambda m: None, train_seqs=[dataclasses.replace(seq, reference=_Poison())]
    )
    assert np.isfinite(a["best_loss"]) and a["epochs_done"] == 2
