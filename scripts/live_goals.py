"""The live benchmark's goals, judged from its results: the latest run, or every run git has kept.

``python -m bench live`` writes ``bench/results/live.json``; each commit of that file is one run. This
judges them with ``bench.live.goals`` (docs/live.md, "Benchmarks"), so a claim such as "met in the last
three runs" comes from a command:

    python scripts/live_goals.py              # the latest run, as the bench prints it
    python scripts/live_goals.py --history    # one row per committed run, newest first (markdown)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.common import RESULTS  # noqa: E402
from bench.live import FOUR_CLIENT_CASES, goals, goals_table  # noqa: E402

PATH = RESULTS / "live.json"
RESULT = PATH.relative_to(ROOT).as_posix()  # as git names it
SERVERS = ("onnxruntime", "pytorch_compiled_busy_poll", "pytorch_compiled", "pytorch", "floor_tpose")


def committed_runs() -> list[dict]:
    """The result document of every commit that changed the result file, newest first."""
    log = subprocess.run(
        ["git", "log", "--format=%h", "--", RESULT], cwd=ROOT, capture_output=True, text=True, check=True
    )
    runs = []
    for commit in log.stdout.split():
        text = subprocess.run(
            ["git", "show", f"{commit}:{RESULT}"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout
        runs.append(json.loads(text))
    return runs


def history_table(runs: list[dict]) -> str:
    """One markdown row per run: its machine and date, then each server's most missed by one of four
    clients (in step / staggered; bold where none), '-' where the run had no such server."""
    head = "| run (code) | machine, date | " + " | ".join(f"`{s}`" for s in SERVERS) + " |"
    lines = [head, "|" + "---|" * (2 + len(SERVERS))]
    for doc in runs:
        machine = doc["machine"]
        four = goals(doc["results"])["four_clients_60hz"]
        cells = []
        for server in SERVERS:
            g = four.get(server)
            if g is None:
                cells.append("-")
                continue
            text = " / ".join(str(g.get(case, "-")) for case, _ in FOUR_CLIENT_CASES)
            cells.append(f"**{text}**" if g["met"] else text)
        cpu = " ".join(machine["cpu"].split()[:2])  # the maker and family: "AMD EPYC", "Intel(R) Xeon(R)"
        lines.append(
            f"| {machine.get('git_commit', '?')} | {cpu}, {machine['date'][:16]} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--history", action="store_true", help="every committed run, one row each")
    args = parser.parse_args(argv)
    if args.history:
        print(history_table(committed_runs()))
    else:
        doc = json.loads(PATH.read_text())
        machine = doc["machine"]
        print(f"{RESULT}: {machine['cpu']}, {machine['date']}, code {machine.get('git_commit')}")
        print(goals_table(goals(doc["results"])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
