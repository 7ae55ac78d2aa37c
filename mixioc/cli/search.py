"""`mixioc search TASK --out FILE`: every method's hyper-parameters chosen on validation
episodes, recorded in a file the user names."""

from __future__ import annotations

from mixioc.cli.common import (
    HelpFormatter,
    list_of,
    task_of,
)
from mixioc.cli.sweeps import add_executor_arguments, executor_of
from mixioc.core.methods import get_method
from mixioc.experiments.protocols import check_record, default_config
from mixioc.experiments.search import run_search


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "search", formatter_class=HelpFormatter, help="choose hyper-parameters (validation)",
        description="Brute-force search of each method's hyper-parameters, scored by the mean\n"
                    "return on validation episodes that the test episodes never use, with\n"
                    "demonstration seeds the sweep never uses. The choices, the whole table and\n"
                    "the cost go into FILE (merged with what it holds, under the task's name);\n"
                    "`reproduce --hyperparameters FILE` then uses them. The package's own\n"
                    "recorded choices are never written.")
    parser.add_argument("task", help="pendulum, hopper, walker2d, or a task you registered")
    parser.add_argument("--out", required=True, metavar="FILE",
                        help="JSON file to record the choices in")
    parser.add_argument("--unbounded", action="store_true", help="pendulum: unbounded torque")
    parser.add_argument("--ablation", metavar="NAME",
                        help="search only the ablation's methods, with its settings fixed; "
                             "`reproduce --ablation NAME --hyperparameters FILE` uses them")
    parser.add_argument("--hyperparameters", metavar="FILE",
                        help="with --ablation: the main search's choices its other methods "
                             "build on (default: the package's)")
    parser.add_argument("--methods", type=list_of(str, "methods"), metavar="M,...",
                        help="search only these methods (a method that builds on another's "
                             "choice takes the recorded one when that is not searched)")
    add_executor_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(run=run, resumable=False)


def run(args) -> int:
    task = task_of(args.task, args.unbounded)
    command = (f"mixioc search {args.task}" + (" --unbounded" if args.unbounded else "")
               + (f" --ablation {args.ablation}" if args.ablation else "")
               + (f" --methods {','.join(args.methods)}" if args.methods else ""))
    if args.hyperparameters is not None:
        check_record(task, args.hyperparameters, args.ablation)
    config = None
    if args.methods:
        for method in args.methods:
            get_method(method)
        config = default_config(task, ablation=args.ablation,
                                hyperparameters=args.hyperparameters, methods=args.methods)
    with executor_of(args) as executor:
        result = run_search(task, args.out, ablation=args.ablation,
                            progress=not args.no_progress, hyperparameters=args.hyperparameters,
                            config=config, command=command, executor=executor)
    for method, chosen in result["chosen"].items():
        print(f"{method}: " + ", ".join(f"{k}={v:g}" for k, v in chosen.items()))
    print(f"search took {result['seconds']:.0f} s; recorded in {args.out}")
    return 0
