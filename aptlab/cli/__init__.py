"""The ``aptlab`` command: a thin layer over the library.

Each sub-command is a module of this package with ``register(subparsers)``, which adds
its parser and sets ``run(args) -> int`` as the handler. This module only parses argv,
configures logging to stderr and turns errors into one line and an exit code:

- 0: success;
- 2: bad usage or bad input (any :class:`~aptlab.errors.AptlabError`, unreadable or
  unwritable files);
- 141 (128 + SIGPIPE, as coreutils): the reader of the output went away (``| head``),
  said nothing;
- other codes are documented by the command that returns them (``aptlab inspect``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from aptlab import __version__
from aptlab.errors import AptlabError

COMMANDS = (
    # sub-command modules of aptlab.cli, in --help order
    "design",
    "inspect",
    "map",
    "importer",
    "replay",
    "compare",
    "evaluate",
    "damage",
    "nightly",
    "status",
    "simulate",
    "paper",
)

EXIT_BAD_INPUT = 2
EXIT_CLOSED_PIPE = 141


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr, exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="aptlab", description="aptlab: the test-data pipeline of a circular "
                     "Accelerated Pavement Testing facility (logs, twin, fusion, damage, recordings)")
    parser.add_argument("--version", action="version", version=f"aptlab {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log lines on stderr (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        importlib.import_module(f"aptlab.cli.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    level = (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    logging.basicConfig(stream=sys.stderr, level=level,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    prog = f"aptlab {args.command}"
    try:
        return args.run(args)
    except AptlabError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:           # `aptlab design --json | head -1`: nobody reads the rest
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # no error at exit's flush
        return EXIT_CLOSED_PIPE
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"{prog}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
