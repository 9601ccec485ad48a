"""Moved to :mod:`dslam.pipeline.plots` (``dslam run`` and ``dslam eval`` draw the map there,
below learn); this path keeps working."""

from dslam.pipeline.plots import ellipse_points, plot_map  # noqa: F401
