"""The project's error types: a user's mistake (bad config, checkpoint or data path), not a bug.

`stp` prints `error: <message>` for a UserError and exits with status 2; `--debug` or STP_DEBUG=1
shows the traceback. Every other exception is a bug and keeps its traceback.
"""

import difflib
from typing import Iterable


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """` (did you mean 'x'?)` for the closest of `known` (difflib), else the empty string."""
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


class UserError(ValueError):
    """Bad input from the user: the message names the file / key / value and what was expected."""


class ConfigError(UserError):
    """A config file or override that does not match its dataclass."""


class CheckpointError(UserError):
    """A checkpoint that cannot be read or does not match what was asked for."""


class DataError(UserError):
    """Data that cannot be used: a missing path, an empty folder, a bad manifest, nothing readable."""
