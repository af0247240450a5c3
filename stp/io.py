"""Files: atomic writes (nothing half-written under the final name), the JSONL appender, the cache root."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator


@contextlib.contextmanager
def atomic_write(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path` (same suffix, so savers that add one do not); it is
    renamed onto `path` when the block succeeds and removed when it fails."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def cache_root() -> Path:
    """The one cache setting: `$STP_CACHE`, default `$XDG_CACHE_HOME/stp` or `~/.cache/stp`.

    Under it: `index/` (video frame counts), `embeddings/` (frozen-encoder features), `corpus/`
    (the default pre-training corpus). `STP_CACHE_DIR` is a deprecated alias of `STP_CACHE`."""
    root = os.environ.get("STP_CACHE")
    if not root and os.environ.get("STP_CACHE_DIR"):
        import warnings

        warnings.warn("STP_CACHE_DIR is deprecated; set STP_CACHE", DeprecationWarning, stacklevel=2)
        root = os.environ["STP_CACHE_DIR"]
    if not root:
        root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "stp"
    return Path(root).expanduser()


def append_jsonl(path: str | Path, record: dict[str, Any]) -> None:
    """Append one JSON line, flushed and fsynced: results are written as they are produced, so a killed
    run keeps every finished record and a rerun can skip them (the one JSONL writer; one line is
    atomic enough for one writer)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as handle:
        handle.write(json.dumps(record) + "\n")
        handle.flush()
        os.fsync(handle.fileno())


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """The records of a JSONL file (none when it does not exist); blank lines and a line cut by a
    kill are skipped (that record is redone)."""
    path = Path(path)
    records = []
    for line in path.read_text().splitlines() if path.is_file() else ():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records
