"""The `graspsel` command: one subcommand per module, each registering its own arguments."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from graspsel._optional import MissingDependencyError, extra_for, missing_message

# name -> module that defines `register(subparsers)`. Each module sets `func` on its parser
# and imports heavy dependencies (torch, cv2) only inside that function, so that
# `graspsel --help` and `graspsel select` work with numpy alone.
_COMMANDS = {
    "select": "graspsel.commands.select",
    "demo": "graspsel.commands.demo",
    "synth": "graspsel.synth.cli",
    "trial": "graspsel.sim.cli",
    "export": "graspsel.export",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graspsel",
        description="Grasp a hanging garment by its collar from RGB-D segmentation.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in _COMMANDS.values():
        importlib.import_module(module).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MissingDependencyError as exc:
        print(f"graspsel {args.command}: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        # A plain `import torch` deep inside a command: still say which extra brings it.
        if exc.name is None or extra_for(exc.name) is None:
            raise
        print(f"graspsel {args.command}: {missing_message(exc.name)}", file=sys.stderr)
        return 2
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"graspsel {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
