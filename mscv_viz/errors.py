"""The project's own error types.

Every reader and validator raises `MscvError` (or a subclass) for bad input, with a message that
names the file and the problem in one line. The CLI turns these into exit code 2 and one line on
stderr; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class MscvError(Exception):
    """Bad input or environment the user can fix; the message is one line for stderr."""


class InputError(MscvError):
    """A file or argument could not be used (unreadable, wrong format, wrong size, ...)."""


class DatasetLayoutError(MscvError):
    """A dataset root does not have the layout of the dataset named."""


class CheckpointError(MscvError):
    """A checkpoint is corrupt or was made for another configuration."""


class MissingDependencyError(MscvError):
    """An optional package is needed for this feature; the message says how to install it."""
