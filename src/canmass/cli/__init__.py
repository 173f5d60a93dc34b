"""``canmass`` command line: one module per command, each with ``add_parser`` and ``main``.

Like cantools' ``subparsers``: this module only dispatches. A command module exposes
``add_parser(subparsers) -> None`` (which sets ``func`` on its parser) and returns an exit code:
0 ok, 1 a failed run, 2 a user error (bad file, bad config) printed without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from canmass import __version__

COMMANDS = ("run", "replay", "simulate", "check", "listen", "demo")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="canmass", description="Online vehicle-mass estimation from CAN (incremental TLS)."
    )
    parser.add_argument("--version", action="version", version=f"canmass {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"canmass.cli.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"canmass.cli.{name}":
                raise
            continue
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0
