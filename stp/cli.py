"""The `stp` command. Each subcommand lives in the module that does its job.

A subcommand is a module of this repository that declares `STP_COMMANDS = {"name": "register"}`
(found in the sources by stp.registry.declared_commands, no reinstall needed), or another package's
`stp.commands` entry point; `register(parser)` adds the command's arguments and sets `func` (called
with the parsed namespace); the first line of its docstring is the command's help. Only the chosen
command's module is imported, so `stp CMD` starts fast, and stp/ names no package above it.

A user's mistake (stp.errors.UserError: ConfigError, CheckpointError, DataError, ...) prints
`error: <message>` and exits with status 2; `--debug` (anywhere on the line) or STP_DEBUG=1 shows
the traceback. So does a PermissionError (a read-only output folder) or a full disk: the machine, not
the code. Any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import errno
import inspect
import os
import sys

from stp.env import setup_environment
from stp.errors import UserError
from stp.registry import commands, load_command

GROUP = "stp.commands"


def command_help(register) -> str:
    """The first line of the register function's docstring, else of its module's."""
    text = register.__doc__ or inspect.getmodule(register).__doc__ or ""
    return text.strip().splitlines()[0].replace("`", "").rstrip(". ") if text.strip() else ""


def version() -> str:
    """The installed distribution's version (stp-toolkit), else pyproject.toml's in a source checkout."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("stp-toolkit")
    except PackageNotFoundError:
        import tomllib
        from pathlib import Path

        return tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]["version"]


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    names = list(commands(GROUP))
    parser = argparse.ArgumentParser(
        prog="stp",
        description="Visual pre-training for robot control: pre-train, post-pre-train, evaluate by behaviour cloning.",
        epilog="commands: " + ", ".join(names) + "\n`stp COMMAND --help` for a command's options; --debug shows tracebacks",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"stp {version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="command")
    chosen = [argv[0]] if argv and argv[0] in names else names if not argv or argv[0] in ("-h", "--help") else []
    for name in chosen:
        register = load_command(name, GROUP)
        text = command_help(register)
        sub = subparsers.add_parser(name, help=text, description=text, formatter_class=argparse.RawDescriptionHelpFormatter)
        if name == (argv[0] if argv else None):
            register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    setup_environment()
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("STP_DEBUG", "") not in ("", "0")
    argv = [a for a in argv if a != "--debug"]
    parser = build_parser(argv)
    args, extra = parser.parse_known_args(argv)
    if extra and isinstance(getattr(args, "overrides", None), list) and all("=" in a and not a.startswith("-") for a in extra):
        args.overrides += extra  # key=value overrides on both sides of a flag (`... max_steps=9 --resume lr=1`)
    elif extra:
        parser.parse_args(argv)  # argparse's own error for what is left
    if getattr(args, "func", None) is None:
        build_parser(["--help"]).print_help()
        return 2 if argv else 0
    try:
        return int(args.func(args) or 0)
    except UserError as error:
        if debug:
            raise
        print(f"error: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # the machine, not the code: no permission (a read-only folder), no space left
        if debug or not (isinstance(error, PermissionError) or error.errno == errno.ENOSPC):
            raise
        where = f"{error.filename}: " if error.filename else ""
        print(f"error: {where}{error.strerror or error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
