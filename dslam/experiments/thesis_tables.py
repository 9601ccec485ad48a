"""Moved to :mod:`dslam.pipeline.thesis_tables` (``dslam run`` writes the car park's table there,
below learn); this path keeps working."""

from dslam.pipeline.thesis_tables import (  # noqa: F401
    ORIGINAL,
    THESIS_ANN,
    THESIS_SLAM,
    half_sq_errors,
    match_to_original,
    table_5_2_markdown,
)
