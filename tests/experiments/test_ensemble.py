"""Fusing several runs' landmark maps into one (dslam.experiments.ensemble.fuse_maps)."""

import numpy as np
import pytest

from dslam.experiments.ensemble import fuse_maps


def _grid(n=12, spacing=4.0):
    rng = np.random.default_rng(0)
    return np.array([[spacing * (i % 4), spacing * (i // 4)] for i in range(n)]) + rng.normal(0, 0.3, (n, 2))


def test_fused_map_is_the_mean_of_each_landmark_over_the_maps():
    truth = _grid()
    rng = np.random.default_rng(1)
    shifts = [np.array([0.2, -0.1]), np.array([-0.3, 0.05]), np.array([0.1, 0.25])]
    maps = [truth[rng.permutation(len(truth))] + s for s in shifts]  # each run lists them in its own order
    out = fuse_maps(maps)
    assert out["n_maps"] == 3 and out["dropped"] == 0 and list(out["support"]) == [3] * len(truth)
    fused = out["landmarks"]
    order = [int(np.argmin(np.linalg.norm(truth - p, axis=1))) for p in fused]
    assert sorted(order) == list(range(len(truth)))
    np.testing.assert_allclose(fused, truth[order] + np.mean(shifts, axis=0), atol=1e-12)


def test_opposite_rotations_about_the_start_cancel():
    truth = _grid()
    start = np.array([1.0, -2.0])

    def turned(deg):
        a = np.deg2rad(deg)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        return (truth - start) @ R.T + start

    one = np.sqrt(np.mean(np.sum((turned(1.0) - truth) ** 2, axis=1)))
    fused = fuse_maps([turned(1.0), turned(-1.0)])["landmarks"]
    order = [int(np.argmin(np.linalg.norm(truth - p, axis=1))) for p in fused]
    assert one > 0.1  # one run's map: 0.17 m off
    # the mean of the two is the truth drawn in towards the start by cos(1 deg): 1.5 mm here
    np.testing.assert_allclose(fused, start + np.cos(np.deg2rad(1.0)) * (truth[order] - start), atol=1e-12)


def test_a_landmark_in_half_the_maps_or_fewer_is_dropped_and_empty_slots_are_ignored():
    truth = _grid(8)
    extra_a, extra_b = np.array([[50.0, 50.0]]), np.array([[-40.0, 10.0]])
    nan = np.full((2, 2), np.nan)
    maps = [np.vstack([truth, extra_a, nan]), np.vstack([nan, truth + 0.1, extra_a + 0.2, extra_b]), truth - 0.1]
    out = fuse_maps(maps)
    assert len(out["landmarks"]) == len(truth) + 1 and out["dropped"] == 1  # extra_b: 1 of 3 maps
    assert sorted(out["support"].tolist()) == [2] + [3] * len(truth)
    kept = out["landmarks"][out["support"] == 2][0]
    np.testing.assert_allclose(kept, [50.1, 50.1], atol=1e-12)
    two = fuse_maps(maps[:2])  # 1 of 2 is not more than half
    assert len(two["landmarks"]) == len(truth) + 1 and two["dropped"] == 1


def test_the_order_of_the_maps_does_not_matter_where_the_landmarks_are_apart():
    """Five maps of 12 landmarks 4 m apart, each off by up to 0.3 m, with their own missing and
    spurious landmarks: every order of the maps gives the same fused map."""
    import itertools

    truth = _grid()
    rng = np.random.default_rng(2)
    maps = [
        np.vstack(
            [np.delete(truth, k, axis=0) + rng.uniform(-0.3, 0.3, (len(truth) - 1, 2)), rng.uniform(40, 60, (1, 2))]
        )
        for k in range(5)
    ]
    want = None
    for order in itertools.permutations(range(5)):
        out = fuse_maps([maps[i] for i in order])
        got = sorted(map(tuple, np.round(out["landmarks"], 12)))
        want = want or got
        assert got == want and len(got) == len(truth) and out["dropped"] == 5


def test_an_empty_map_is_a_run_with_no_landmarks_and_counts_among_the_maps():
    truth = _grid(6)
    for empty in ([], np.full((3, 2), np.nan)):
        out = fuse_maps([empty, truth, truth + 0.1])  # 2 of 3 maps: kept
        assert len(out["landmarks"]) == len(truth) and out["n_maps"] == 3
        np.testing.assert_allclose(np.sort(out["landmarks"], axis=0), np.sort(truth + 0.05, axis=0), atol=1e-12)
        assert len(fuse_maps([empty, empty, truth])["landmarks"]) == 0  # 1 of 3
    assert fuse_maps([[]])["landmarks"].shape == (0, 2)


def test_one_map_is_returned_as_it_is_and_far_landmarks_do_not_merge():
    truth = _grid(6)
    np.testing.assert_array_equal(fuse_maps([truth])["landmarks"], truth)
    far = fuse_maps([truth, truth + 5.0], radius=1.0)  # 5 m apart everywhere: nothing associates
    assert len(far["landmarks"]) == 0 and far["dropped"] == 2 * len(truth)


@pytest.mark.parametrize(
    "maps, radius, message",
    [
        ([], 1.0, "at least one map"),
        ([np.zeros((3, 3))], 1.0, "map 0: expected shape"),
        ([np.zeros((3, 2))], 0.0, "radius must be > 0"),
    ],
)
def test_bad_input_is_refused_with_the_reason(maps, radius, message):
    with pytest.raises(ValueError, match=message):
        fuse_maps(maps, radius)
