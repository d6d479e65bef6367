"""The one error type of the dataset store."""

from __future__ import annotations


class DatasetError(ValueError):
    """A dataset file is missing, malformed or holds invalid values, or an output would overwrite data.

    The message names the file (or folder) and the problem in one line."""
