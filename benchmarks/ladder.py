"""The model-free ladder in one table: a row per rung (a finished `mixioc reproduce` sweep),
its methods' normalised scores at a few N, and each sweep's wall time.

Reads the sweeps' `summary.json` (and a `bc-tuned` sweep of the same draws where one was run
into FOLDER-bc-tuned); it measures nothing itself. The rungs and their commands:

    mixioc reproduce pendulum-learned --out runs/ladder/pendulum-learned
    mixioc reproduce inverted-pendulum --out runs/ladder/inverted-pendulum
    ...   (benchmarks/ladder.sh runs them all, timed into runs/ladder/times.tsv)

    .venv/bin/python benchmarks/ladder.py [runs/ladder]
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

RUNGS = ("pendulum-learned", "inverted-pendulum", "inverted-double-pendulum",
         "inverted-pendulum-coverage", "inverted-double-pendulum-coverage", "hopper-coverage")
METHODS = ("iocfdmq", "iocfod", "bc", "bc-tuned")


def _scores(summary: dict) -> dict:
    """{method: {N: normalised score}}, IOCfDMQ's best mix at each N."""
    out: dict = {}
    for line in summary["lines"]:
        for point in line["points"]:
            best = out.setdefault(line["method"], {})
            n = point["n_pairs"]
            best[n] = max(best.get(n, -float("inf")), point["normalized"])
    return out


def main(root: Path) -> None:
    times = {}
    if (root / "times.tsv").is_file():
        with open(root / "times.tsv") as stream:
            times = {row[0]: int(row[1]) for row in csv.reader(stream, delimiter="\t")}
    print("| rung | N | " + " | ".join(METHODS) + " | wall s |")
    print("|---|---|" + "---|" * (len(METHODS) + 1))
    for rung in RUNGS:
        path = root / rung / "summary.json"
        if not path.is_file():
            continue
        scores = _scores(json.loads(path.read_text()))
        tuned = root / f"{rung}-bc-tuned" / "summary.json"
        if rung == "pendulum-learned":  # BC never reads G: the known pendulum's draws
            tuned = root / "pendulum-bc-tuned" / "summary.json"
        if tuned.is_file():
            scores.update(_scores(json.loads(tuned.read_text())))
        for i, n in enumerate(sorted({n for by_n in scores.values() for n in by_n})):
            cells = [f"{scores[m][n]:.2f}" if n in scores.get(m, {}) else "" for m in METHODS]
            wall = times.get(rung, "") if i == 0 else ""
            print(f"| {rung if i == 0 else ''} | {n} | " + " | ".join(cells) + f" | {wall} |")
    print("\nnormalised score (0 random, 1 expert), mean over seeds; iocfdmq: its best mix at "
          "each N")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/ladder"))
