"""The ``jlm-env`` command. Each sub-command lives beside the code it drives and registers itself here
through a ``register(subparsers)`` function, so this file only lists them."""

from __future__ import annotations

import argparse
import importlib
import sys

#: sub-command module -> the function that adds its parsers.
SUBCOMMANDS: tuple[str, ...] = (
    "jlm_env.data.cli",  # data import / data info
    "policies.train",  # train
    "jlm_env.evaluation.cli",  # evaluate / render / demo
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jlm-env",
        description="Full-body tracking from a headset and two controllers: import motion data, train "
        "trackers, and evaluate them with kinematic and MuJoCo physics metrics.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name != name:
                raise
            continue
        module.register(sub)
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
