"""The errors that a bad input raises (the lowest layer, so that every layer can raise them).

``dslam`` turns both into a message and exit status 2 (never a traceback). They are
re-exported where they were first defined: ``dslam.config.ConfigError`` and
``dslam.data.stream.DataError`` are these classes.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """Invalid configuration: unknown key, wrong type, out-of-range value, bad file."""


class DataError(ValueError):
    """A dataset that cannot be used; the message names dataset, file, field and row."""


class OutputError(ValueError):
    """An output folder that cannot be written (a file, under a file, not writable); exit 2 like the
    others. Raised by :func:`dslam.io.check_output_dir` before any work."""
