"""Run benchmarks: ``python -m bench`` (all) or ``python -m bench import_fk physics``.

Each ``bench/NAME.py`` has ``main() -> None`` that measures and calls ``bench.common.write_result``.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str]) -> int:
    names = argv or sorted(p.stem for p in HERE.glob("*.py") if p.stem not in {"__init__", "__main__", "common"})
    for name in names:
        print(f"== bench {name}", flush=True)
        importlib.import_module(f"bench.{name}").main()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
