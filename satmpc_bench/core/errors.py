"""Errors a user can cause and fix; the CLI turns these into one-line messages.

Anything that is not a :class:`UserError` is a bug and keeps its traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """An expected failure caused by input the user controls (config, paths, results).

    A config can be wrong in several places at once, and a user fixes them in one edit
    only when told all of them: ``lines`` holds one problem per entry (the CLI prints each
    as its own ``error:`` line); ``str()`` joins them with line breaks.
    """

    def __init__(self, *lines: str) -> None:
        super().__init__("\n".join(lines))
        self.lines: tuple[str, ...] = lines

    def within(self, source: object) -> UserError:
        """The same problems, each line prefixed with the file they were found in."""
        return type(self)(*(f"{source}: {line}" for line in self.lines))


class ConfigError(UserError):
    """A config file that cannot be read or does not describe a valid experiment."""


class ResultsError(UserError):
    """A run directory that is missing, incomplete, corrupt or of an unknown schema."""


class WriteError(UserError):
    """A run directory that cannot be written (a full disk, a permission, a vanished
    mount): the chunks already written are kept, and the run can be resumed."""
