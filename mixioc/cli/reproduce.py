"""`mixioc reproduce TASK`: a task's whole sweep (the paper's figures), resumable."""

from __future__ import annotations

import dataclasses
import shlex
from pathlib import Path

from mixioc.cli.common import (
    HelpFormatter,
    fraction,
    joined,
    list_of,
    positive_int,
    seed_list,
    task_of,
)
from mixioc.cli.sweeps import add_executor_arguments, executor_of
from mixioc.core.errors import MixiocError
from mixioc.core.methods import get_method
from mixioc.experiments.protocols import check_record, default_config
from mixioc.experiments.report import markdown_table
from mixioc.experiments.sweep import run_sweep
from mixioc.experiments.task_protocols import outputs as task_outputs
from mixioc.tasks import PENDULUM
from mixioc.tasks.field import PROTOCOLS, FieldTask, field_task
from mixioc.tasks.gym import GymTask
from mixioc.tasks.registry import TASKS


def add_parser(commands) -> None:
    full, quick = (default_config(PENDULUM, q) for q in (False, True))
    parser = commands.add_parser(
        "reproduce", formatter_class=HelpFormatter, help="run a task's sweep (resumable)",
        description="Run a task's sweep: every (method, mix, N, seed) fit, evaluated on the\n"
                    "test episodes; writes the results table, the figures, table.md and\n"
                    "summary.json. An interrupted run resumes from its finished cells when\n"
                    "started again. Unset options take the task's full protocol, or with\n"
                    "--quick a smaller one (pendulum: N "
                    f"{joined(quick.n_pairs)}; seeds {joined(quick.seeds)}; fractions "
                    f"{joined(quick.suboptimal_fractions)}; {quick.episodes} episodes).\n"
                    "pendulum: Fig. 1; hopper, walker2d: Fig. 2a (dynamics error) and 2b.")
    parser.add_argument("task", help="pendulum, hopper, walker2d, or a task you registered")
    parser.add_argument("--quick", action="store_true", help="a smaller sweep (see above)")
    parser.add_argument("--out", metavar="DIR",
                        help="output folder (default: runs/TASK, with -quick, -label-flip and "
                             "-ablation-NAME suffixes)")
    parser.add_argument("--unbounded", action="store_true", help="pendulum: unbounded torque")
    parser.add_argument("--ablation", metavar="NAME",
                        help="pendulum: IOCfDMQ (and for some, IOCfOD) with settings changed: "
                             "no-hinge, no-hinge-optimal-regulariser, "
                             "no-hinge-optimal-normaliser, raw-loss, box-normaliser, squashed "
                             "(learned dynamics and observed: also joint); "
                             "a gymnasium task: squashed, wide, joint")
    parser.add_argument("--protocol", choices=PROTOCOLS,
                        help="a gymnasium task with an expert (hopper, walker2d): one of the "
                             "mixed-quality literature's protocols instead of the paper's: K "
                             "labelled expert episodes and a pool of 10 K expert and random "
                             "episodes (pool), of expert episodes, some with random controls "
                             "(noisy-expert), or the pool with expert episodes kept one pair "
                             "in 20 (subsampled); every method on the same pairs")
    parser.add_argument("--mode", choices=("rollout", "label-flip"),
                        help="pendulum: how sub-optimal pairs are made (default: rollout)")
    parser.add_argument("--n-pairs", type=list_of(positive_int, "positive integers"),
                        metavar="N,...",
                        help=f"numbers of pairs (pendulum default: {joined(full.n_pairs)})")
    parser.add_argument("--extended-pairs", type=list_of(positive_int, "positive integers"),
                        metavar="N,...", help="further N for the returns only (hopper, walker2d)")
    parser.add_argument("--seeds", type=seed_list, metavar="S,...",
                        help=f"seeds, e.g. 0-9 or 0,1,2 (default: {joined(full.seeds)})")
    parser.add_argument("--methods", type=list_of(str, "methods"), metavar="M,...",
                        help=f"methods (pendulum default: all, {joined(full.methods)})")
    parser.add_argument("--suboptimal-fractions", metavar="F,...",
                        type=list_of(fraction, "numbers in [0, 1]"),
                        help="sub-optimal fractions of the mixed methods (pendulum default: "
                             f"{joined(full.suboptimal_fractions)})")
    parser.add_argument("--episodes", type=positive_int, metavar="E",
                        help=f"test episodes per fit (default: {full.episodes})")
    parser.add_argument("--max-steps", type=positive_int, metavar="K",
                        help=f"most optimiser steps per fit (default: {full.fit.max_steps})")
    parser.add_argument("--hyperparameters", metavar="FILE",
                        help="the choices of your own `mixioc search` (default: the package's "
                             "recorded ones)")
    add_executor_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(run=run, resumable=True)


def default_out(args, task) -> Path:
    name = task.slug + ("-quick" if args.quick else "")
    if args.mode not in (None, "rollout"):
        name += f"-{args.mode}"
    if args.ablation is not None:
        name += f"-ablation-{args.ablation}"
    return Path("runs") / name


def with_protocol(task, protocol: str | None):
    """`task` on a field `protocol` (`mixioc.tasks.field`): the registered `TASK-PROTOCOL`
    where there is one, else built from the task's expert."""
    if protocol is None:
        return task
    if isinstance(task, FieldTask) or not isinstance(task, GymTask) or not task.has_expert():
        raise MixiocError(f"--protocol: for a gymnasium task with an expert (hopper, "
                          f"walker2d), not {task.name}")
    return TASKS.get(f"{task.name}-{protocol}") or field_task(task, protocol)


def config_of(args):
    """The sweep configuration a parsed `mixioc reproduce` command line runs."""
    task = with_protocol(task_of(args.task, args.unbounded, args.mode), args.protocol)
    if not task.has_expert():
        raise MixiocError(f"{task.name} has no expert, so there is no sweep to reproduce; "
                          "record demonstrations with `mixioc record` and fit them")
    for method in args.methods or ():
        get_method(method)
    changes = {"n_pairs": args.n_pairs, "seeds": args.seeds, "methods": args.methods,
               "suboptimal_fractions": args.suboptimal_fractions, "episodes": args.episodes,
               "extended_pairs": args.extended_pairs}
    if args.hyperparameters is not None:
        check_record(task, args.hyperparameters, args.ablation)
    config = default_config(task, args.quick, args.ablation, args.hyperparameters,
                            **{k: v for k, v in changes.items() if v is not None})
    if args.max_steps is not None:
        config = dataclasses.replace(config, fit=config.fit.replace(max_steps=args.max_steps))
    return config


def run(args) -> int:
    config = config_of(args)
    out = Path(args.out) if args.out is not None else default_out(args, config.task)
    with executor_of(args) as executor:
        summary = run_sweep(config, out, progress=not args.no_progress, executor=executor,
                            command=shlex.join(["mixioc", *args.argv]))
    print(markdown_table(summary))
    outputs = task_outputs(config.task)
    names = [outputs["returns"], outputs["returns_figure"], "table.md"]
    if summary["paired"]:
        names.insert(2, outputs["paired_figure"])
    if summary["dynamics"]:
        names[1:1] = [outputs["dynamics"], outputs["dynamics_figure"]]
    for name in names:
        print(out / name)
    return 0
