"""The model-free ladder in one table: a row per rung (a finished `mixioc reproduce` sweep),
its methods' normalised scores at a few N, and each sweep's wall time.

Reads the sweeps' `summary.json`; it measures nothing itself. A method a rung's folder lacks
comes from a sweep of the same draws: FOLDER-bc-tuned (a `--methods` sweep beside it), and
for an ablation's rung (IOC only) its base task's folders. The rungs and their commands:

    mixioc reproduce pendulum-learned --out runs/ladder/pendulum-learned
    mixioc reproduce inverted-pendulum --out runs/ladder/inverted-pendulum
    ...
    mixioc reproduce hopper-coverage --ablation squashed --out runs/ladder/hopper-coverage-squashed
    mixioc reproduce walker2d-coverage --ablation squashed
        (--out runs/ladder/walker2d-coverage-squashed)
    mixioc reproduce walker2d-coverage --methods bc,bc-tuned
        (--out runs/ladder/walker2d-coverage-bc-tuned)
    mixioc reproduce hopper-coverage --ablation joint --out runs/ladder/hopper-coverage-joint
    mixioc reproduce walker2d-coverage --ablation joint
        (--out runs/ladder/walker2d-coverage-joint)
    (benchmarks/probes/ladder.sh runs them all, timed into runs/ladder/times.tsv)

    .venv/bin/python benchmarks/probes/ladder.py [runs/ladder]
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

RUNGS = ("pendulum-learned", "inverted-pendulum", "inverted-double-pendulum",
         "inverted-pendulum-coverage", "inverted-double-pendulum-coverage", "hopper-coverage",
         "hopper-coverage-squashed", "hopper-coverage-joint", "walker2d-coverage-squashed",
         "walker2d-coverage-joint")
BASE_OF = {"hopper-coverage-squashed": "hopper-coverage",
           "hopper-coverage-joint": "hopper-coverage",
           "walker2d-coverage-squashed": "walker2d-coverage",
           "walker2d-coverage-joint": "walker2d-coverage"}
"""An ablation's rung: the folder its other methods come from (the same draws)."""


def _others(rung: str) -> list[str]:
    """The folders a rung's missing methods are read from, in order."""
    if rung == "pendulum-learned":  # BC never reads G: the known pendulum's draws
        return ["pendulum-bc-tuned"]
    base = BASE_OF.get(rung)
    return [f"{rung}-bc-tuned"] + ([base, f"{base}-bc-tuned"] if base else [])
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
        for other in _others(rung):
            if (root / other / "summary.json").is_file():
                extra = _scores(json.loads((root / other / "summary.json").read_text()))
                scores.update({m: v for m, v in extra.items() if m not in scores})
        for i, n in enumerate(sorted({n for by_n in scores.values() for n in by_n})):
            cells = [f"{scores[m][n]:.2f}" if n in scores.get(m, {}) else "" for m in METHODS]
            wall = times.get(rung, "") if i == 0 else ""
            print(f"| {rung if i == 0 else ''} | {n} | " + " | ".join(cells) + f" | {wall} |")
    print("\nnormalised score (0 random, 1 expert), mean over seeds; iocfdmq: its best mix at "
          "each N")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/ladder"))
