"""The `stp` command. Each subcommand lives in the module that does its job.

A module listed here exposes `register(parser)`, which adds its arguments and sets
`func` (called with the parsed namespace). Only the chosen subcommand's module is
imported, so `stp --help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("eval.pipeline:register", "the default pipeline: corpus -> tiny STP -> demos -> BC vs random init -> table"),
    "pretrain": ("stp.train:register_pretrain", "pre-train an encoder (MAE or STP) on videos, frames or LeRobot datasets"),
    "post-pretrain": ("stp.train:register_post_pretrain", "continue pre-training a checkpoint on task demonstrations"),
    "demos": ("eval.demos:register", "collect expert demonstrations (or the default video corpus) into LeRobot datasets"),
    "bc": ("eval.bc:register", "train and evaluate behaviour cloning on a frozen encoder"),
    "report": ("eval.report:register", "tables and plots from results JSONL files"),
    "attention": ("stp.attention:register", "[CLS] attention maps of encoders, as a PNG grid"),
    "maskvit": ("maskvit.cli:register", "MaskViT: tokenizer, training, prediction, planning"),
    "experts": ("eval.experts.evaluate:register", "measure the experts of a suite (success / return, time)"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="stp",
        description="Visual pre-training for robot control: pre-train, post-pre-train, evaluate by behaviour cloning.",
        epilog="commands:\n" + "\n".join(f"  {name:<14} {text}" for name, (_, text) in COMMANDS.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    subparsers = parser.add_subparsers(dest="command", metavar="command")
    if argv and argv[0] in COMMANDS:
        name = argv[0]
        target, text = COMMANDS[name]
        module_name, function_name = target.split(":")
        sub = subparsers.add_parser(name, help=text, description=text)
        getattr(importlib.import_module(module_name), function_name)(sub)
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2 if argv else 0
    result = args.func(args)
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
