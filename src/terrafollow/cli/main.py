"""``terrafollow`` entry point: discovers every command module in this package.

Each module ``terrafollow.cli.<name>`` that defines ``register(subparsers)`` adds its own
sub-command and sets ``func(args) -> int`` as the parser default. Errors terrafollow raises on
bad input print one line naming the file, line or point, and exit with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

import terrafollow
from terrafollow.errors import TerrafollowError

EXIT_INPUT_ERROR = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="terrafollow",
        description="Hold a constant height above ground from a DEM: inspect terrain, check, simulate, tune and fly missions.",
    )
    parser.add_argument("--version", action="version", version=f"terrafollow {terrafollow.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    package = importlib.import_module("terrafollow.cli")
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
        if info.name in {"main", "common"} or info.name.startswith("_"):
            continue
        module = importlib.import_module(f"terrafollow.cli.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return EXIT_INPUT_ERROR
    try:
        return int(args.func(args) or 0)
    except TerrafollowError as exc:
        print(f"terrafollow: error: {exc}", file=sys.stderr)
        return EXIT_INPUT_ERROR
    except KeyboardInterrupt:
        print("terrafollow: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
