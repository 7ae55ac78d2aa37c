"""`mixioc demos TASK`: the demonstration set of one sweep cell, exactly as the sweep draws it."""

from __future__ import annotations

import dataclasses

from mixioc.cli.common import HelpFormatter, fraction, positive_int, seed, task_of
from mixioc.core.io import default_cache_dir
from mixioc.core.minari_io import to_minari


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "demos", formatter_class=HelpFormatter, help="write a demonstration set of a task",
        description="Write the demonstrations of one cell of a task's sweep: N pairs, a\n"
                    "fraction of them sub-optimal (on the pendulum u = -u*; on a gymnasium\n"
                    "task the last pairs of random episodes that fell), with next states.\n"
                    "The same (fraction, N, seed) gives exactly the set the sweep fits on.")
    parser.add_argument("task", help="a task: pendulum, hopper, walker2d, or your registered one")
    parser.add_argument("--pairs", type=positive_int, required=True, metavar="N",
                        help="number of state-control pairs, optimal plus sub-optimal")
    parser.add_argument("--suboptimal-fraction", type=fraction, required=True, metavar="F",
                        help="fraction of the pairs that are sub-optimal, in [0, 1]")
    parser.add_argument("--seed", type=seed, default=0, help="seed of the draw")
    parser.add_argument("--out", required=True, metavar="FILE", help="npz file to write")
    parser.add_argument("--mode", choices=("rollout", "label-flip"), default="rollout",
                        help="pendulum: sub-optimal pairs along rollouts of the flipped policy, "
                             "or flipped controls at expert states")
    parser.add_argument("--unbounded", action="store_true",
                        help="pendulum: unbounded torque (default: torque in [-2, 2])")
    parser.add_argument("--minari", metavar="ID",
                        help="also export the set as a local Minari dataset with this id, "
                             "e.g. mixioc/pendulum-v0 (under $MINARI_DATASETS_PATH)")
    parser.set_defaults(run=run)


def run(args) -> int:
    task = task_of(args.task, args.unbounded, args.mode)
    # A gymnasium task's pools are made once and kept in the cache folder.
    data = task.prepare(default_cache_dir() / "pools" / task.slug, seeds=(args.seed,))
    task.check_pairs(data, [(args.pairs, args.suboptimal_fraction)])
    demos = task.demonstrations(data, args.suboptimal_fraction, args.pairs, args.seed)
    # The seed and N are not in the arrays; recording them lets `fit` default to the sweep's.
    demos = dataclasses.replace(demos, metadata={**demos.metadata, "task": task.name,
                                                 "n_pairs": args.pairs, "seed": args.seed})
    demos.save(args.out)
    if args.minari is not None:
        to_minari(demos, args.minari)
        print(f"exported as the local Minari dataset {args.minari}")
    print(f"wrote {args.out}: {demos.n} pairs ({demos.n_optimal} optimal, "
          f"{demos.n_suboptimal} sub-optimal), {task.title}, seed {args.seed}")
    return 0
