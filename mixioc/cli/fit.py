"""`mixioc fit FILE [FILE ...] (--system NAME | --env ENV_ID)`: one model, saved."""

from __future__ import annotations

import dataclasses
import sys

from mixioc.cli.common import (
    HelpFormatter,
    control_cost,
    list_of,
    parse_settings,
    positive_int,
    seed,
    task_of,
)
from mixioc.core.builtin import SYSTEMS
from mixioc.core.config import FitConfig
from mixioc.core.data import Demonstrations
from mixioc.core.dynamics import LearnedSystem
from mixioc.core.encoder import EncoderConfig, check_observations
from mixioc.core.errors import MixiocError
from mixioc.core.fit import fit
from mixioc.core.methods import METHODS, get_method
from mixioc.core.minari_io import from_minari
from mixioc.experiments.fitting import fit_model
from mixioc.experiments.protocols import fit_defaults


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "fit", formatter_class=HelpFormatter, help="fit a model on demonstration files",
        description="Fit one model on one or more demonstration files (concatenated) and save\n"
                    "it. --system NAME fits on a built-in system; --env ENV_ID on a task or any\n"
                    "gymnasium environment: a task with a known model uses it, any other gets\n"
                    "the dynamic network learned from the files' transitions (the model file\n"
                    "keeps it). The fit starts from the library's defaults (on learned\n"
                    "dynamics: the squashed policy, V and the dynamics fitted together), the\n"
                    "task's mini-batch size and its recorded choices for the method; --set\n"
                    "changes any FitConfig field, e.g. --set max_steps=2000 --set\n"
                    "hidden=32,32 --set joint_dynamics=false. Observations (images, range\n"
                    "readings) go through --encoder: an encoder is learned from the files'\n"
                    "frames and next frames, and the dynamics and V are fit in its latent.")
    parser.add_argument("demos", metavar="FILE", nargs="+",
                        help="demonstration files (npz), or with --minari one dataset id")
    parser.add_argument("--minari", action="store_true",
                        help="FILE is a local Minari dataset id (under $MINARI_DATASETS_PATH)")
    parser.add_argument("--optimal-episodes", type=list_of(seed, "non-negative integers"),
                        metavar="ID,...", help="with --minari: these episodes are optimal, "
                        "the rest sub-optimal (default: the dataset's own labels)")
    parser.add_argument("--optimal-return-quantile", type=float, metavar="Q",
                        help="with --minari: episodes whose return is at or above the "
                             "Q-quantile are optimal")
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--system", metavar="NAME",
                       help=f"a built-in system, one of: {', '.join(SYSTEMS)}")
    where.add_argument("--env", metavar="ENV_ID",
                       help="a task (pendulum, hopper, ...) or any gymnasium id (MODULE:ENV_ID "
                            "imports the module that registers it)")
    parser.add_argument("--method", default="iocfdmq", metavar="M",
                        help=f"one of: {', '.join(METHODS)}")
    parser.add_argument("--control-cost", metavar="R",
                        help="with --env: R as one number (R = r I) or d_u numbers (its "
                             "diagonal); default the task's, the identity for an environment "
                             "mixioc does not know (its scale is absorbed by V)")
    parser.add_argument("--out", required=True, metavar="MODEL", help="npz file to write")
    parser.add_argument("--seed", type=seed, default=None,
                        help="seed of the network initialisation (default: the seed recorded "
                             "in the first demonstration file, as the sweep uses, else 0)")
    parser.add_argument("--set", action="append", metavar="NAME=VALUE",
                        help="override a FitConfig field; repeatable; tuples comma-separated")
    parser.add_argument("--encoder", metavar="SHAPE",
                        help="with --env: the states are observations of --frames frames each, "
                             "newest first, every frame flattened: SHAPE is a frame's HxW "
                             "(an image, e.g. 32x32; pooled 2 x 2 where the sides are even) "
                             "or its D (a vector of readings). pendulum-pixels and "
                             "pendulum-range imply their own")
    parser.add_argument("--frames", type=positive_int, metavar="K",
                        help="with --encoder: frames per observation (default 2)")
    parser.add_argument("--encoder-set", action="append", metavar="NAME=VALUE",
                        help="override an EncoderConfig field (pool, steps, frame_latent, "
                             "prediction_weight, ...); repeatable")
    parser.add_argument("--progress", action="store_true", help="show the fit's progress")
    parser.set_defaults(run=run)


def read_demonstrations(args) -> Demonstrations:
    """The files, concatenated, or with --minari a local Minari dataset split by the rule."""
    if not args.minari:
        if args.optimal_episodes is not None or args.optimal_return_quantile is not None:
            raise MixiocError("--optimal-episodes and --optimal-return-quantile need --minari")
        parts = [Demonstrations.load(path) for path in args.demos]
        if len(parts) == 1:
            return parts[0]
        first = parts[0].metadata
        merged = {"parts": [p.metadata for p in parts],
                  **{k: first[k] for k in ("task", "env_id", "seed") if k in first}}
        return Demonstrations.concatenate(parts, metadata=merged)
    if len(args.demos) != 1:
        raise MixiocError("--minari reads one dataset id")
    if args.optimal_episodes is not None and args.optimal_return_quantile is not None:
        raise MixiocError("give one of --optimal-episodes and --optimal-return-quantile")
    rule = None
    if args.optimal_episodes is not None:
        rule = {"episodes": list(args.optimal_episodes)}
    elif args.optimal_return_quantile is not None:
        rule = {"return_quantile": args.optimal_return_quantile}
    return from_minari(args.demos[0], rule)


def _builtin_task(name: str):
    """The registered task whose known model is the built-in system `name`, if there is one
    (its recorded choices are the fit's defaults)."""
    from mixioc.tasks.registry import TASKS

    return next((t for t in TASKS.values()
                 if t.system() is not None and t.system().name == name), None)


def _encoder_config(args, task) -> EncoderConfig | None:
    """The observations' layout (--encoder, --frames, or an observed task's own) and the
    encoder's settings (--encoder-set on top)."""
    config = getattr(task, "encoder_config", None)
    if args.encoder is not None:
        try:
            shape = tuple(int(part) for part in args.encoder.lower().split("x"))
        except ValueError:
            raise MixiocError(f"--encoder: a frame's shape is HxW or D, got "
                              f"{args.encoder!r}") from None
        even = len(shape) == 2 and all(side % 2 == 0 for side in shape)
        config = EncoderConfig(frame_shape=shape, frames=args.frames or 2,
                               pool=2 if even else 1)
    elif args.frames is not None:
        raise MixiocError("--frames needs --encoder SHAPE")
    elif config is None and args.encoder_set:
        raise MixiocError(f"--encoder-set needs --encoder SHAPE ({task.name} has no encoder)")
    if config is None:
        return None
    settings = parse_settings(args.encoder_set, EncoderConfig, "--encoder-set")
    layout = {"frame_shape", "frames"} & set(settings)
    if layout:
        raise MixiocError(f"--encoder-set {', '.join(sorted(layout))}: the layout is given by "
                          "--encoder and --frames")
    config = dataclasses.replace(config, **settings)
    config.validate()
    return config


def run(args) -> int:
    demos = read_demonstrations(args)
    method = get_method(args.method)
    if args.system is not None:
        if args.system not in SYSTEMS:
            raise MixiocError(f"unknown system {args.system!r}; choose from "
                              f"{', '.join(SYSTEMS)}")
        if args.control_cost is not None:
            raise MixiocError("--control-cost: with --env only (a built-in system has its R)")
        task = _builtin_task(args.system)
        made_on = demos.metadata.get("task")
        if made_on in SYSTEMS and made_on != args.system:
            print(f"mixioc: warning: {args.demos[0]} was made on {made_on}, fitting on "
                  f"{args.system}", file=sys.stderr)
        if args.encoder is not None or args.encoder_set or args.frames is not None:
            raise MixiocError("--encoder is for --env (a built-in system's states are given)")
        encoder_config = None
    else:
        task = task_of(args.env)
        encoder_config = _encoder_config(args, task)
    if args.env is not None and encoder_config is not None:
        check_observations(demos.states, encoder_config, "the files' states (observations)")
        if demos.control_dim != task.control_dim:
            raise MixiocError(f"the demonstrations have d_u = {demos.control_dim}; "
                              f"{task.name} has d_u = {task.control_dim}")
    elif args.env is not None:
        if (demos.state_dim, demos.control_dim) != (task.state_dim, task.control_dim):
            raise MixiocError(f"the demonstrations have d_x = {demos.state_dim}, d_u = "
                              f"{demos.control_dim}; {task.name} has d_x = {task.state_dim}, "
                              f"d_u = {task.control_dim}")
    config = fit_defaults(task, method) if task is not None else FitConfig()
    config = config.replace(**parse_settings(args.set))
    recorded = demos.metadata.get("seed")
    fit_seed = args.seed if args.seed is not None else (
        recorded if isinstance(recorded, int) else 0)
    if args.system is not None:
        model = fit(SYSTEMS[args.system](), demos, method.name, seed=fit_seed, config=config,
                    progress=args.progress)
    else:
        cost = None
        if args.control_cost is not None:
            if task.system() is not None and encoder_config is None:
                raise MixiocError(f"--control-cost: {task.name} has a known model with its "
                                  "own R")
            cost = control_cost(args.control_cost, task.control_dim, task.control_cost)
        model = fit_model(task, demos, method, fit_seed, config, cost, encoder_config,
                          progress=args.progress)
    system, encoder = model.system, model.encoder
    model.save(args.out)
    info = model.info
    loss = f", loss {info['loss']:.4g}" if "loss" in info else ""
    learned = " with dynamics learned from the files" if isinstance(system, LearnedSystem) else ""
    if encoder is not None:
        learned = f", in the latent of an encoder learned from them{learned}"
    print(f"fit {method.name} on {demos.n} pairs ({args.system or task.name}{learned}, seed "
          f"{fit_seed}): {info['steps']} steps{loss}, {info['fit_seconds']:.1f} s; wrote "
          f"{args.out}")
    return 0
