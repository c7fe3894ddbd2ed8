"""Errors a user can cause and fix; the CLI turns these into one-line messages.

Anything that is not a :class:`UserError` is a bug and keeps its traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """An expected failure caused by input the user controls (config, paths, results)."""


class ConfigError(UserError):
    """A config file that cannot be read or does not describe a valid experiment."""


class ResultsError(UserError):
    """A run directory that is missing, incomplete, corrupt or of an unknown schema."""


class WriteError(UserError):
    """A run directory that cannot be written (a full disk, a permission, a vanished
    mount): the chunks already written are kept, and the run can be resumed."""
