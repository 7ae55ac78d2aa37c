"""`mixioc compare RUN [BASELINE_RUN]`: one method of a sweep against a method of another
sweep with the same draws (an ablation against the full method, a learned model against the
known one), or of the same sweep (one mix against another), paired by N and seed."""

from __future__ import annotations

import json
from pathlib import Path

from mixioc.cli.common import HelpFormatter, fraction
from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_text
from mixioc.experiments.paired import paired_differences, paired_table
from mixioc.experiments.records import read_rows


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "compare", formatter_class=HelpFormatter, help="pair a method of two sweeps by seed",
        description="Pair METHOD of the sweep in RUN with BASELINE (default METHOD) of the\n"
                    "sweep in BASELINE_RUN (default RUN), N by N, seed by seed, and mix by mix\n"
                    "unless --baseline-share names the baseline's mix. Both sweeps must draw\n"
                    "the same pairs and test episodes (one task, or its known- and learned-\n"
                    "dynamics variants, e.g. pendulum and pendulum-learned). Prints the\n"
                    "mean difference of normalised scores with its 95% bootstrap interval,\n"
                    "the seeds ahead and behind, and the failing seeds. Examples:\n"
                    "  mixioc compare runs/pendulum runs/pendulum-ablation-no-hinge --method "
                    "iocfdmq\n"
                    "  mixioc compare runs/pendulum --method iocfdmq --share 0.05 "
                    "--baseline-share 0.1\n"
                    "  mixioc compare runs/pendulum-learned runs/pendulum --method iocfdmq")
    parser.add_argument("run_dir", metavar="RUN", help="a sweep folder (`mixioc reproduce --out`)")
    parser.add_argument("baseline_run", metavar="BASELINE_RUN", nargs="?",
                        help="another sweep folder (default: RUN)")
    parser.add_argument("--method", required=True, help="the method of RUN, e.g. iocfdmq")
    parser.add_argument("--baseline", metavar="METHOD",
                        help="the method of BASELINE_RUN (default: --method)")
    parser.add_argument("--share", type=fraction, metavar="F",
                        help="only this sub-optimal share of METHOD (default: each)")
    parser.add_argument("--baseline-share", type=fraction, metavar="F",
                        help="pair with this share of BASELINE (default: the same share)")
    parser.add_argument("--json", metavar="OUT", help="also write the comparison as JSON")
    parser.set_defaults(run=run)


def _sweep(folder: Path) -> tuple[dict, list[dict]]:
    manifest = folder / "sweep.json"
    try:
        recorded = json.loads(manifest.read_text())
        described = recorded["config"]
        # sweeps written before `draws` was recorded draw what their task does
        described["draws"] = recorded.get("draws", described["task"])
    except (OSError, json.JSONDecodeError, KeyError, TypeError, AttributeError):
        raise MixiocError(f"{folder} holds no sweep (no readable sweep.json)") from None
    tables = [folder / name for name in ("results.csv", "returns.csv") if (folder / name).is_file()]
    if not tables:
        raise MixiocError(f"{folder} holds no results table yet")
    try:
        with tables[0].open() as stream:
            columns = stream.readline().strip().split(",")
    except (OSError, UnicodeDecodeError):
        columns = []
    needed = {"method", "suboptimal_fraction", "n_pairs", "seed", "normalized_score"}
    if not needed <= set(columns):
        raise MixiocError(f"{tables[0]} is not a sweep's results table")
    return described, read_rows(tables[0], columns)


def run(args) -> int:
    run_dir = Path(args.run_dir)
    base_dir = Path(args.baseline_run) if args.baseline_run else run_dir
    (ours, rows), (theirs, base_rows) = _sweep(run_dir), _sweep(base_dir)
    for field in ("draws", "episodes"):
        if ours.get(field) != theirs.get(field):
            raise MixiocError(f"{run_dir} and {base_dir} differ in {field}, so their seeds do "
                              "not share pairs or test episodes; only sweeps with the same "
                              "draws pair")
    baseline = args.baseline or args.method
    other = args.baseline_share

    def named(method, folder, share):
        return f"{method}{'' if share is None else f' {share:.0%}'} ({folder.name})"

    labels = (named(args.method, run_dir, None), named(baseline, base_dir, other))
    lines = paired_differences(rows, args.method, baseline, base_rows, labels, args.share,
                               other)
    if not lines:
        raise MixiocError(f"no (mix, N, seed) has both {args.method} in {run_dir} and "
                          f"{baseline} in {base_dir}")
    for line in lines:  # the labels name the runs; the mix goes in front
        line["label"] = f"{line['suboptimal_fraction']:.0%}: {line['label']}"
    print(paired_table(lines))
    if args.json:
        atomic_write_text(Path(args.json), json.dumps(lines, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0
