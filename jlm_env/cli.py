"""The ``jlm-env`` command. Each sub-command lives beside the code it drives and adds its parsers through a
``register(subparsers)`` function: the core's own are listed here; other packages (this project's trackers
among them: ``jlm-env train``) add theirs as entry points of group ``jlm_env.commands``. Building the parser
imports no torch, so ``jlm-env --help`` is fast."""

from __future__ import annotations

import argparse
import importlib
import sys
from importlib import metadata

#: The core's sub-command modules.
CORE_SUBCOMMANDS: tuple[str, ...] = (
    "jlm_env.data.cli",  # data import / data info
    "jlm_env.evaluation.cli",  # evaluate / render / demo
)
ENTRY_POINT_GROUP = "jlm_env.commands"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jlm-env",
        description="Full-body tracking from a headset and two controllers: import motion data, train "
        "trackers, and evaluate them with kinematic and MuJoCo physics metrics.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in CORE_SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        ep.load()(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
