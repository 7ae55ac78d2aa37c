"""`mixioc record ENV_ID --policy FILE.py:FUNCTION ...`: a user's own policy run in a gymnasium
environment, its transitions written as a demonstration file."""

from __future__ import annotations

import dataclasses

import numpy as np

from mixioc.cli.common import HelpFormatter, non_negative, positive_int, seed
from mixioc.tasks.episodes import check_environment, load_function, record_episodes
from mixioc.tasks.gym import GymTask
from mixioc.tasks.registry import TASKS


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "record", formatter_class=HelpFormatter,
        help="record your own policy's episodes in a gymnasium environment",
        description="Run a Python function (a batch of observations (n, d_obs) in, controls\n"
                    "(n, d_u) out) in a gymnasium environment with Box spaces and write every\n"
                    "transition, with next states, episode ids and one quality label, as a\n"
                    "demonstration file. With --noise STD the environment is driven by the\n"
                    "function's control plus Gaussian noise (clipped to the action box). With\n"
                    "--label optimal the file keeps the clean control as the demonstrated one\n"
                    "and the executed one for learning the dynamics; with --label suboptimal\n"
                    "or unlabelled the executed control is the demonstrated one (what was\n"
                    "done). Unlabelled pairs (a pool whose quality nobody judged) train every\n"
                    "method's dynamics and DWBC's and ISW-BC's discriminators, never\n"
                    "IOCfDMQ's hinge.")
    parser.add_argument("env", metavar="ENV_ID",
                        help="a gymnasium id, or MODULE:ENV_ID to import the module that "
                             "registers it")
    parser.add_argument("--policy", required=True, metavar="FILE.py:FUNCTION",
                        help="the policy, from a file or an importable module (MODULE:NAME)")
    parser.add_argument("--episodes", type=positive_int, required=True, metavar="K")
    parser.add_argument("--seed", type=seed, default=0,
                        help="the first episode's reset seed (then seed + 1, ...)")
    parser.add_argument("--label", choices=("optimal", "suboptimal", "unlabelled"),
                        required=True,
                        help="the quality of every recorded pair")
    parser.add_argument("--noise", type=non_negative, default=0.0, metavar="STD",
                        help="Gaussian action noise added to the executed controls")
    parser.add_argument("--max-steps", type=positive_int, metavar="T",
                        help="most steps per episode (default: the environment's time limit)")
    parser.add_argument("--out", required=True, metavar="FILE", help="npz file to write")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


def run(args) -> int:
    env_id = TASKS[args.env].env_id if isinstance(TASKS.get(args.env), GymTask) else args.env
    spec = check_environment(env_id, known=[n for n, t in TASKS.items()
                                            if isinstance(t, GymTask)])
    policy = load_function(args.policy)
    demos = record_episodes(env_id, policy, args.episodes, args.seed,
                            optimal=args.label == "optimal", noise=args.noise,
                            max_steps=args.max_steps, progress=not args.no_progress)
    if args.label == "unlabelled":
        demos = dataclasses.replace(demos, unlabelled=np.ones(demos.n, bool),
                                    metadata={**demos.metadata, "label": "unlabelled"})
    demos.save(args.out)
    returns = demos.metadata["returns"]
    fell = len(demos.metadata["terminated_episodes"])
    print(f"wrote {args.out}: {demos.n} {args.label} pairs from {args.episodes} episodes of "
          f"{env_id} (d_x = {spec.state_dim}, d_u = {spec.control_dim}; return "
          f"{sum(returns) / len(returns):.1f} on average, {fell} terminated early"
          + (f", action noise {args.noise:g}" if args.noise else "") + ")")
    return 0
