"""`python -m eval.benchmark` (the Makefile's `make benchmark-cpu`): the same command as `stp benchmark`, with its
one-line errors."""

import sys

from stp.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["benchmark", *sys.argv[1:]]))
