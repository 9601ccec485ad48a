"""Maps produced by our EKF-SLAM on the simulator: (SLAM estimate, truth) pairs.

Used by the thesis-ANN protocol "train on the simulator, test on the car park".
Each seed draws its own systematic odometry error (steering bias, speed scale),
so the maps carry errors of the kind the car park shows; the filter uses the
car park's reference noise settings.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from dslam import metrics
from dslam.config import load_config
from dslam.pipeline.execute import execute
from dslam.pipeline.load import load_data
from dslam.pipeline.summary import final_map


def simulated_maps(
    seeds: Optional[Sequence[int]] = None, n_seeds: int = 10, config: str = "configs/sim.yaml", radius: float = 1.0
) -> list[tuple[np.ndarray, np.ndarray]]:
    """One (slam (n, 2), true (n, 2)) pair of matched landmarks per seed.

    The seed fixes the simulator's noise and its systematic errors (steering bias
    uniform in +-2 deg, speed scale error uniform in +-3 %).
    """
    seeds = list(range(n_seeds)) if seeds is None else list(seeds)
    pairs = []
    for s in seeds:
        rng = np.random.default_rng(10_000 + s)
        bias, scale = rng.uniform(-2.0, 2.0), rng.uniform(-0.03, 0.03)
        cfg = load_config(
            config,
            [
                f"sim.seed={s}",
                f"sim.steer_bias_deg={bias}",
                f"sim.speed_scale_error={scale}",
                "noise.control_std=[0.7, 7.0]",
                "noise.init_std=[0.1, 0.1, 15.0]",
                "sim.init_std=[0.1, 0.1, 2.0]",
                "output.plots=false",
            ],
        )
        seq = load_data(cfg)
        res, _, _ = execute(cfg, seq)
        lms, _, _ = final_map(res)
        rep = metrics.match_landmarks(lms, seq.truth.landmarks, radius=radius)
        if rep["matched"] == 0:
            continue
        ie, it = np.array(rep["pairs"]).T
        pairs.append((lms[ie], seq.truth.landmarks[it]))
    return pairs
