"""Where the default pre-training corpus lives, and how the data layer gets it.

The corpus is a LeRobot dataset at `{cache_root()}/corpus/{CORPUS_NAME}`. stp/ does not know how
to render it: a package above registers a builder on the `stp.corpus` entry point (eval/corpus.py:
noisy MetaWorld experts on non-evaluation tasks), which `default_sources` runs on first use. Without
a builder the error names the command that builds the corpus.
"""

from __future__ import annotations

from pathlib import Path

from stp.data.config import SourceConfig
from stp.data.lerobot import is_dataset
from stp.errors import DataError
from stp.io import cache_root
from stp.registry import Registry

CORPUS_NAME = "metaworld-v1"
BUILD_COMMAND = "stp demos --corpus"

# name -> callable(root: Path) -> Path that renders the corpus into root if it is missing.
CORPUS_BUILDERS = Registry("corpus builder", group="stp.corpus")


def default_corpus_root() -> Path:
    """$STP_CACHE/corpus/metaworld-v1 (default ~/.cache/stp/corpus/metaworld-v1)."""
    return cache_root() / "corpus" / CORPUS_NAME


def default_sources(root: str | Path | None = None) -> list[SourceConfig]:
    """The default corpus as a data source, built on first use by the registered builder."""
    root = (default_corpus_root() if root is None else Path(root)).expanduser().resolve()
    if CORPUS_NAME in CORPUS_BUILDERS:
        root = CORPUS_BUILDERS.get(CORPUS_NAME)(root)
    if not is_dataset(root):
        raise DataError(f"the default corpus {root} does not exist; build it with `{BUILD_COMMAND}` "
                        "or give data sources (--data PATH)")
    return [SourceConfig(kind="lerobot", path=str(root))]
