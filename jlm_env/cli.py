"""The ``jlm-env`` command. Each sub-command lives beside the code it drives and adds its parsers through a
``register(subparsers)`` function: the core's own are listed here; other packages (this project's trackers
among them: ``jlm-env train``) add theirs as entry points of group ``jlm_env.commands``. Building the parser
imports no torch, so ``jlm-env --help`` is fast."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from importlib import metadata

#: The core's sub-command modules.
CORE_SUBCOMMANDS: tuple[str, ...] = (
    "jlm_env.data.cli",  # data import / data info
    "jlm_env.evaluation.cli",  # evaluate / render / demo
    "jlm_env.live.cli",  # serve / stream
)
ENTRY_POINT_GROUP = "jlm_env.commands"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jlm-env",
        description="Full-body tracking from a headset and two controllers: import motion data, train "
        "trackers, and evaluate them with kinematic and MuJoCo physics metrics.",
        epilog="A failing command prints one line naming what is at fault and exits with status 2 "
        "(something given was wrong: a name, a path, a value) or 1 (the work itself failed); --debug "
        "prints the traceback.",
    )
    parser.add_argument(
        "--debug", action="store_true", help="on an error, show the Python traceback (also JLM_ENV_DEBUG=1)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in CORE_SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        ep.load()(sub)
    return parser


#: Errors that mean the command was given something wrong (a name, a path, a value): exit status 2.
USAGE_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,
    TypeError,
    LookupError,
    FileNotFoundError,
    NotADirectoryError,
    IsADirectoryError,
)


def main(argv: list[str] | None = None) -> int:
    """Run one command; errors become one line on stderr (the traceback with ``--debug``)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - every failure gets its one line; --debug re-raises
        if args.debug or os.environ.get("JLM_ENV_DEBUG") == "1":
            raise
        usage = isinstance(err, USAGE_ERRORS)
        what = str(err) if usage and str(err) else f"{type(err).__name__}: {err}"
        print(f"jlm-env {args.command}: error: {what}", file=sys.stderr)
        if not usage:
            print("(run again with --debug for the traceback)", file=sys.stderr)
        return 2 if usage else 1


if __name__ == "__main__":
    sys.exit(main())
