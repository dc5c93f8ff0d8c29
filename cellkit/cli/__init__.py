"""cellkit: calibrate a multi-camera robot cell, review it in the browser, and track the people in it.

`cellkit COMMAND --help` lists every option of a command; README.md says what each command reads and writes."""

# Each command group lives in its own module with ``register(subparsers)`` (COMMAND_MODULES below).

from __future__ import annotations

import argparse
import importlib
import sys

from cellkit.core.errors import CellkitError

# Command-group modules, imported lazily so `cellkit report` does not pay for onnxruntime or panel.
COMMAND_MODULES = {
    "detect": "cellkit.cli.calibrate",
    "calibrate": "cellkit.cli.calibrate",
    "report": "cellkit.cli.calibrate",
    "export": "cellkit.cli.calibrate",
    "demo": "cellkit.cli.demo",
    "synth": "cellkit.cli.synth",
    "pose": "cellkit.cli.pose",
    "views": "cellkit.cli.pose",
    "lift": "cellkit.cli.pose",
    "drift": "cellkit.cli.drift",
    "refine": "cellkit.cli.drift",
    "serve": "cellkit.cli.serve",
    "handeye": "cellkit.cli.handeye",
    "depth": "cellkit.cli.depth",
    "import": "cellkit.cli.caliscope",
    "evaluate": "cellkit.cli.caliscope",
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The full parser, or just the group that handles command ``only``."""
    parser = argparse.ArgumentParser(prog="cellkit", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    modules = [COMMAND_MODULES[only]] if only in COMMAND_MODULES else dict.fromkeys(COMMAND_MODULES.values())
    for name in modules:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue  # a command group not built yet
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cellkit`` script; returns the process exit code."""
    argv = sys.argv[1:] if argv is None else argv
    first = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(first).parse_args(argv)
    try:
        if getattr(args, "scheduler", None):  # a one-line error before any work, not after it
            from cellkit.cli._progress import require_reachable

            require_reachable(args.scheduler)
        return int(args.func(args) or 0)
    except CellkitError as exc:
        print(f"cellkit {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
