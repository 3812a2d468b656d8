"""`stylemotion` command line. Each sub-command lives in its own module in this package
and exposes ``register(subparsers)``; the module sets ``func`` on its parser.

User errors (StylemotionError) print one clear line and exit with status 2.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from stylemotion.errors import Cancelled, StylemotionError

# Module names under stylemotion.cli, one per sub-command (or group of them).
COMMAND_MODULES = (
    "info",
    "analyse",
    "beats",
    "sample",
    "retarget",
    "style",
    "render",
    "simulate",
    "batch",
    "generate",
    "tempos",
    "live",
    "show",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="stylemotion",
        description="Human dance captures to humanoid robot motions inside the robot's limits.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(f"stylemotion.cli.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except StylemotionError as error:
        print(f"stylemotion: error: {error}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Cancelled):
        print("stylemotion: cancelled", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (``stylemotion beats F | head``): stop quietly, as a shell
        # tool does; stdout is pointed at devnull so the exit flush cannot fail again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
