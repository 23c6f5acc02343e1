"""Run benchmarks: ``python -m bench`` (all) or ``python -m bench import_fk physics``.

Each ``bench/NAME.py`` has ``main() -> None`` that measures and calls ``bench.common.write_result``.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str]) -> int:
    known = sorted(p.stem for p in HERE.glob("*.py") if p.stem not in {"__init__", "__main__", "common"})
    names = argv or known
    unknown = [n for n in names if n not in known]
    if unknown:
        print(
            f"python -m bench: unknown benchmark(s) {unknown}; known: {known}. "
            "A benchmark's own options go to its module, e.g. python -m bench.evaluate --bf16",
            file=sys.stderr,
        )
        return 2
    for name in names:
        print(f"== bench {name}", flush=True)
        importlib.import_module(f"bench.{name}").main()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
