"""eval's entries in stp's registries: the builder of the default pre-training corpus. stp's registries
import this module on their first lookup of an unknown name (stp/registry.py); nothing else imports it."""

from __future__ import annotations

from eval.corpus import ensure_corpus
from stp.data.corpus import CORPUS_BUILDERS, CORPUS_NAME

CORPUS_BUILDERS.register(CORPUS_NAME, ensure_corpus)
