"""`mixioc train-expert TASK`: an sbx CrossQ expert for a gymnasium task (extra `experts`)."""

from __future__ import annotations

import os

from mixioc.cli.common import HelpFormatter, positive_int, seed


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "train-expert", formatter_class=HelpFormatter,
        help="train an expert (needs the 'experts' extra)",
        description="Train an sbx CrossQ expert on a gymnasium task (hopper, walker2d, ...),\n"
                    "keep the best actor by validation return and write it where `reproduce`\n"
                    "finds it. Resumes from its checkpoint in --work when started again.")
    parser.add_argument("task", help="a gymnasium task: hopper, walker2d, or a registered one")
    parser.add_argument("--steps", type=positive_int, default=250_000,
                        help="environment steps in all")
    parser.add_argument("--work", metavar="DIR", help="checkpoints (default: runs/experts/TASK)")
    parser.add_argument("--out", metavar="FILE",
                        help="the expert file (default: the shipped one)")
    parser.add_argument("--seed", type=seed, default=0, help="training seed")
    parser.add_argument("--eval-every", type=positive_int, default=10_000,
                        help="steps between validation evaluations")
    parser.add_argument("--stop-at", type=float, metavar="RETURN",
                        help="end once a validation return reaches this")
    parser.set_defaults(run=run, resumable=True)


def run(args) -> int:
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                                       "intra_op_parallelism_threads=1")
    from mixioc.tasks.train_expert import train_expert

    result = train_expert(args.task, args.steps, args.work, args.out, args.seed,
                          args.eval_every, stop_at=args.stop_at)
    print(f"best validation return {result['best_return']:.0f} at step {result['best_step']}; "
          f"expert written to {result['expert']}")
    return 0
