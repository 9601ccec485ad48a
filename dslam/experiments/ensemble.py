"""Seed ensembles of landmark maps: the runs' final maps fused into one, without any truth.

Runs of one config that differ only in their training seed start from the same pose and see
the same data, so their maps share a frame; what differs between them is, mostly, the heading
error each filter built up as it went (the car-park map protocol's maps: one rotation about the
start each, of either sign). :func:`fuse_maps` averages such maps landmark by landmark. It
associates landmarks across the maps by their estimated positions alone: it takes no truth.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dslam.metrics import match_landmarks


def fuse_maps(maps: Sequence, radius: float = 1.0) -> dict:
    """Fuse the final landmark maps of several runs into one.

    The maps are taken in the order given. The first map's landmarks start one cluster each;
    each later map's landmarks are assigned one-to-one to the clusters' current means
    (:func:`dslam.metrics.match_landmarks`, pairs at most ``radius`` apart), and its unassigned
    landmarks start new clusters. A cluster with members from more than half of the maps is a
    landmark of the fused map, at the mean of its members; the others (a landmark that only a
    minority of the runs made) are dropped. Every map counts among the M, one with no landmarks
    (a run that lost its map) too. The result does not depend on the order where each
    landmark's estimates lie within ``radius`` of each other and farther than ``radius`` from
    every other landmark's; where two landmarks' estimates come closer than that (a spurious
    landmark beside a real one, say), the assignment, and so the result, can depend on it.

    Args:
        maps: M >= 1 arrays (K_i, 2) of landmark positions (an empty one may be ``[]``); rows
            with a non-finite coordinate (empty slots) are ignored.
        radius: association gate between a landmark and a cluster's mean [m].

    Returns:
        dict with ``landmarks`` (F, 2), the fused map; ``support`` (F,) int, how many of the maps
        each fused landmark has a member from; ``n_maps`` M; ``dropped``, the number of clusters
        seen in at most half of the maps.
    """
    if len(maps) == 0:
        raise ValueError("fuse_maps needs at least one map, got none")
    radius = float(radius)
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    clusters: list[list[np.ndarray]] = []
    for i, m in enumerate(maps):
        m = np.asarray(m, dtype=float)
        m = m.reshape(0, 2) if m.size == 0 else m
        if m.ndim != 2 or m.shape[1] != 2:
            raise ValueError(f"map {i}: expected shape (K, 2), got {m.shape}")
        m = m[np.all(np.isfinite(m), axis=1)]
        if clusters and len(m):
            means = np.array([np.mean(c, axis=0) for c in clusters])
            match = match_landmarks(m, means, radius)
            for a, b in match["pairs"]:
                clusters[b].append(m[a])
            new = match["spurious_indices"]
        else:
            new = range(len(m))
        clusters += [[m[a]] for a in new]
    support = np.array([len(c) for c in clusters], dtype=int)  # one member per map: assignment is one-to-one
    keep = 2 * support > len(maps)
    fused = np.array([np.mean(c, axis=0) for c, k in zip(clusters, keep) if k]).reshape(-1, 2)
    return {"landmarks": fused, "support": support[keep], "n_maps": len(maps), "dropped": int((~keep).sum())}
