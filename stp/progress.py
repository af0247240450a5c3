"""Progress bars: one tqdm factory for every job, quiet under `--no-progress` and when the output is not a
terminal (SLURM logs, pipes, CI), so logs hold lines instead of `\\r` updates."""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm


_enabled = True  # off for the whole process: `disable()` (a command's --no-progress)


def disable() -> None:
    """No bars for the rest of this process (a command's `--no-progress` where its bars take no setting)."""
    global _enabled
    _enabled = False


def interactive() -> bool:
    """Whether bars can redraw in place: stdout and stderr (where tqdm writes) are both terminals."""
    return sys.stdout.isatty() and sys.stderr.isatty()


def bar(iterable: Any = None, *, progress: bool = True, **kwargs: Any) -> tqdm:
    """`tqdm(iterable, **kwargs)`, disabled unless `progress` is true and the output is a terminal."""
    disable = kwargs.pop("disable", False) or not progress or not _enabled or not interactive()
    return tqdm(iterable, disable=disable, dynamic_ncols=True, **kwargs)
