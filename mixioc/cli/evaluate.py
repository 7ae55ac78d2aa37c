"""`mixioc evaluate MODEL [--env ENV_ID]`: a saved model's average return on its task."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mixioc.cli.common import HelpFormatter, positive_int, seed, task_of
from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_text
from mixioc.core.model import load
from mixioc.tasks.registry import TASKS


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "evaluate", formatter_class=HelpFormatter, help="evaluate a saved model",
        description="Run a saved model's policy on its task (a gymnasium environment in\n"
                    "gymnasium itself) and print the mean ± std of the return. Where the task\n"
                    "has an expert, also the normalised score (return - random) / (expert -\n"
                    "random), with the expert and random returns measured on the same episodes.")
    parser.add_argument("model", metavar="MODEL", help="model file written by `mixioc fit`")
    parser.add_argument("--env", metavar="ENV_ID",
                        help="the task or gymnasium id to evaluate on (default: the one the "
                             "model was fitted for); another one is refused")
    parser.add_argument("--episodes", type=positive_int, default=100, help="test episodes")
    parser.add_argument("--seed", type=seed, default=None,
                        help="the episodes' seed: the first reset seed of a gymnasium task "
                             "(default 0), the start-state key of the pendulum (default 10000, "
                             "the sweep's test key)")
    parser.add_argument("--seed-key", type=seed, dest="seed", help="the pendulum's name for "
                        "--seed")
    parser.add_argument("--json", nargs="?", const="-", metavar="OUT",
                        help="write the result as JSON to OUT (alone: print it)")
    parser.set_defaults(run=run)


def _fitted_for(model) -> str | None:
    """The task a model says it was fitted for: recorded by `fit --env`, or its system's."""
    return model.metadata.get("task") or model.metadata.get("env_id") or model.system.name


def _names(*names) -> set[str]:
    """Every name a task goes by: its task name and its gymnasium id, with and without the
    'module:' that imports it."""
    return {n.rpartition(":")[2] for n in names if n} | {n for n in names if n}


def _check_observations(path, model, task) -> None:
    """A model with an encoder reads the observations that its task gives, of its layout; a
    model of states reads states."""
    own = getattr(task, "encoder_config", None)
    if model.encoder is None:
        if own is not None:
            raise MixiocError(f"{path} reads states, and {task.name} gives observations of "
                              f"{own.observation_dim} numbers; fit it with --encoder")
        return
    mine = model.encoder.config
    layout = (mine.frames, tuple(mine.frame_shape))
    if own is None or (own.frames, tuple(own.frame_shape)) != layout:
        gives = "states" if own is None else (f"{own.frames} frames of "
                                              f"{tuple(own.frame_shape)}")
        raise MixiocError(f"{path} reads observations of {mine.frames} frames of "
                          f"{tuple(mine.frame_shape)}, and {task.name} gives {gives}")


def run(args) -> int:
    model = load(args.model)
    fitted_for = _fitted_for(model)
    if args.env is not None:
        task = task_of(args.env)
        wanted = _names(task.name, getattr(task, "env_id", None), args.env)
        fitted = _names(model.metadata.get("task"), model.metadata.get("env_id"),
                        model.system.name)
        if fitted and not fitted & wanted:
            raise MixiocError(f"{args.model} was fitted for {fitted_for}, not {args.env}")
    elif fitted_for is None:
        raise MixiocError(f"{args.model} does not say which task it was fitted for; give --env")
    else:
        try:
            task = task_of(fitted_for)
        except MixiocError:
            tasks = ", ".join(TASKS)
            raise MixiocError(f"{args.model} was fit on {fitted_for!r}, which no task simulates "
                              f"(tasks: {tasks}); give --env") from None
    _check_observations(args.model, model, task)
    if model.encoder is not None and model.system.control_dim != task.control_dim:
        raise MixiocError(f"{args.model} has d_u = {model.system.control_dim}; {task.name} "
                          f"has d_u = {task.control_dim}")
    if model.encoder is None and (model.system.state_dim, model.system.control_dim) != (
            task.state_dim, task.control_dim):
        raise MixiocError(f"{args.model} has d_x = {model.system.state_dim}, d_u = "
                          f"{model.system.control_dim}; {task.name} has d_x = {task.state_dim}, "
                          f"d_u = {task.control_dim}")
    data = task.reference_data() if task.has_expert() else None
    episode_seed = task.first_seed("test") if args.seed is None else args.seed
    returns = task.evaluate(data, [model.policy_fn()], args.episodes, seed=episode_seed)[0]
    mean, std = float(np.mean(returns)), float(np.std(returns))
    report = {"model": str(args.model), "method": model.method, "task": task.name,
              "episodes": args.episodes, "seed": episode_seed, "mean_return": mean,
              "std_return": std}
    if data is not None:
        refs = task.references(data, args.episodes, seed=episode_seed)
        spread = refs["expert"]["mean"] - refs["random"]["mean"]
        report.update(normalized_score=(mean - refs["random"]["mean"]) / spread, references=refs)
    if args.json == "-":
        print(json.dumps(report, indent=2))
        return 0
    if args.json is not None:
        atomic_write_text(Path(args.json), json.dumps(report, indent=2) + "\n")
    print(f"{model.method} on {task.name}, {args.episodes} episodes:")
    print(f"  return {mean:.1f} ± {std:.1f}" + (
        f", normalised score {report['normalized_score']:.3f}" if data is not None else ""))
    if data is not None:
        print("  " + ", ".join(f"{name} {r['mean']:.1f} ± {r['std']:.1f}"
                               for name, r in report["references"].items()))
    if args.json is not None:
        print(f"wrote {args.json}")
    return 0
