"""Motion, measurement and noise models used inside the filter."""
