"""fit_known_capacity: a known-association run needs no slot beyond the stream's ids."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dslam.data.sim import simulate
from dslam.filter.build import build_model, fit_known_capacity
from dslam.filter.groups import group_steps, to_device
from dslam.filter.scan import run_filter
from tests.helpers_sim import sim_config


def test_cut_capacity_gives_the_same_run():
    cfg = sim_config("unicycle", "known", duration=20.0, capacity=40)
    seq = simulate(cfg)
    ids = np.unique(seq.steps.z_id[seq.steps.z_mask])
    model = build_model(cfg)
    small = fit_known_capacity(model, seq.steps.z_id, seq.steps.z_mask)
    assert small.capacity == ids.size < 40
    steps = to_device(group_steps(seq.steps), jnp.float64)
    run = jax.jit(lambda m: run_filter(m, steps, jnp.asarray(seq.pose0)))
    a, b = run(model), run(small)
    np.testing.assert_allclose(np.asarray(b.out.pose), np.asarray(a.out.pose), atol=1e-10)
    np.testing.assert_allclose(np.asarray(b.out.nis), np.asarray(a.out.nis), rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(np.asarray(b.out.decision), np.asarray(a.out.decision))
    D = 3 + 2 * small.capacity
    np.testing.assert_allclose(np.asarray(b.final.cov), np.asarray(a.final.cov)[:D, :D], atol=1e-12)
    assert not np.any(np.asarray(a.final.active)[small.capacity :])


def test_other_modes_and_enough_capacity_are_untouched():
    cfg = sim_config("unicycle", "nn", duration=5.0, capacity=40)
    seq = simulate(cfg)
    model = build_model(cfg)
    assert fit_known_capacity(model, seq.steps.z_id, seq.steps.z_mask) is model
    cfg = sim_config("unicycle", "known", duration=5.0, capacity=2)
    model = build_model(cfg)
    assert fit_known_capacity(model, seq.steps.z_id, seq.steps.z_mask) is model


def test_observations_without_an_id_keep_the_capacity():
    """In known mode an observation with id -1 is associated by nearest neighbour and may
    take a slot of its own: the capacity is left as configured."""
    cfg = sim_config("unicycle", "known", duration=5.0, capacity=40)
    seq = simulate(cfg)
    z_id = seq.steps.z_id.copy()
    k = np.argwhere(seq.steps.z_mask)[0]
    z_id[k[0], k[1]] = -1
    model = build_model(cfg)
    assert fit_known_capacity(model, z_id, seq.steps.z_mask) is model
