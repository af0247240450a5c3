"""Files: atomic writes (nothing half-written under the final name, modes that respect the umask),
the JSONL appender and reader, file locks, checksums, the cache root."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator

from stp.errors import DataError, UserError

log = logging.getLogger("stp.io")


def umask() -> int:
    """The process umask (read by setting it, then restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def open_mode(path: str | Path, folder: bool = False) -> None:
    """Give a temp file (0600) or folder (0700) the mode a plain `open` / `mkdir` would: 0666 / 0777 less the umask,
    so a labmate can read a run's outputs where the umask allows it."""
    os.chmod(path, (0o777 if folder else 0o666) & ~umask())


def writable_folder(path: str | Path, what: str = "output folder") -> Path:
    """Create `path` (and parents) as a folder, or raise a UserError naming why it cannot be one:
    a file in the way, no permission."""
    path = Path(path)
    for parent in (path, *path.parents):
        if parent.exists() and not parent.is_dir():
            raise UserError(f"{what} {path}: {parent} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UserError(f"{what} {path}: cannot create it ({error.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UserError(f"{what} {path} is not writable")
    return path


@contextlib.contextmanager
def atomic_write(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path` (same suffix, so savers that add one do not); it is
    renamed onto `path` when the block succeeds and removed when it fails."""
    path = Path(path)
    writable_folder(path.parent)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    tmp = Path(name)
    open_mode(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text_atomic(path: str | Path, text: str) -> None:
    """`text` into `path` through atomic_write: a reader sees the old file or the new one, never half of it."""
    with atomic_write(path) as tmp:
        tmp.write_text(text)


@contextlib.contextmanager
def file_lock(path: str | Path, what: str = "") -> Iterator[None]:
    """An exclusive lock on `path` (created) for the block: two processes writing one output wait for
    each other instead of interleaving (`what` is logged while waiting)."""
    path = Path(path)
    writable_folder(path.parent)
    with open(path, "a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.warning("waiting for another process that holds %s%s", path, f" ({what})" if what else "")
            fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes (the checksum recorded beside a checkpoint's tensors)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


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


def _repair_last_line(path: Path) -> None:
    """Cut a partial last line (a writer killed mid-line) so the next record starts on its own line."""
    with open(path, "rb+") as handle:
        size = handle.seek(0, os.SEEK_END)
        if size == 0:
            return
        handle.seek(size - 1)
        if handle.read(1) == b"\n":
            return
        block = min(size, 1 << 20)
        while True:  # find the last newline, reading backwards
            handle.seek(size - block)
            data = handle.read(block)
            cut = data.rfind(b"\n")
            if cut >= 0 or block == size:
                break
            block = min(size, block * 2)
        keep = size - block + cut + 1 if cut >= 0 else 0
        log.warning("%s: dropping a partial last line (%d bytes; a writer was killed mid-record)", path, size - keep)
        handle.truncate(keep)


def append_jsonl(path: str | Path, record: dict[str, Any]) -> None:
    """Append one JSON line, flushed and fsynced: results are written as they are produced, so a killed
    run keeps every finished record and a rerun can skip them (the one JSONL writer). A partial last
    line left by a killed writer is cut first, so the new record is never glued onto it."""
    path = Path(path)
    writable_folder(path.parent)
    line = json.dumps(record) + "\n"
    if path.is_file():
        _repair_last_line(path)
    with path.open("a") as handle:
        handle.write(line)
        handle.flush()
        os.fsync(handle.fileno())


def read_jsonl(path: str | Path, strict: bool = False) -> list[dict[str, Any]]:
    """The records of a JSONL file (none when it does not exist); see iter_jsonl."""
    return [record for _, record in iter_jsonl(path, strict)]


def iter_jsonl(path: str | Path, strict: bool = False) -> Iterator[tuple[int, dict[str, Any]]]:
    """(line number, record) of each JSON-object line of a JSONL file; blank lines are skipped.

    A last line cut by a kill is skipped (that record is redone; with `strict`, with a warning). Without
    `strict` a missing file has no records and other bad lines are skipped too; with `strict`, a missing file,
    a line that is not JSON or not a JSON object is a DataError naming the file and line (the one JSONL reader)."""
    path = Path(path)
    if strict and not path.is_file():
        raise DataError(f"{path}: not found" if not path.exists() else f"{path} is not a file")
    try:
        text = path.read_text() if path.is_file() else ""
    except (OSError, UnicodeDecodeError) as error:
        raise DataError(f"{path}: cannot read it ({error})") from None
    lines = text.splitlines()
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as error:
            if number == len(lines) and not text.endswith("\n"):
                if strict:
                    log.warning("%s: skipping the cut last line %d (a writer was killed mid-record)", path, number)
                continue
            if strict:
                raise DataError(f"{path}:{number}: not valid JSON ({error.msg}): {line[:60]!r}") from None
            continue
        if not isinstance(record, dict):
            if strict:
                raise DataError(f"{path}:{number}: not a JSON object (a {type(record).__name__})")
            continue
        yield number, record
