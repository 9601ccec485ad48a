"""Moved to :mod:`dslam.pipeline.health` (every run checks its covariances there, below learn);
this path keeps working."""

from dslam.pipeline.health import (  # noqa: F401
    FIX_HINT,
    DivergedError,
    check_covariance,
    covariance_fault,
)
