"""`python -m eval.benchmark` (the Makefile's `make benchmark-cpu`): the same command as `stp benchmark`."""

import argparse
import sys

from eval.benchmark.command import register

if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m eval.benchmark", description=register.__doc__)
    register(parser)
    args = parser.parse_args(sys.argv[1:])
    raise SystemExit(args.func(args))
