"""The `mixioc` command: a thin shell over the Python API.

    mixioc demos pendulum --pairs 100 --suboptimal-fraction 0.1 --seed 0 --out demos.npz
    mixioc fit demos.npz --system pendulum --method iocfdmq --out model.npz
    mixioc evaluate model.npz
    mixioc reproduce pendulum --quick

Every subcommand calls functions a user can call from Python (`mixioc.fit`, `mixioc.load`,
`mixioc.experiments.pendulum.run_sweep`, ...), with the settings the Fig. 1 sweep uses, so a
number printed here is the number the sweep would give. Bad input (`mixioc.MixiocError`) prints
one line `mixioc: error: ...` and exits with status 2; nothing is written unless a command
succeeds (files are written atomically).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import typing
from pathlib import Path

import jax
import numpy as np

from mixioc.core.builtin import SYSTEMS
from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.fit import METHODS, FitConfig, fit
from mixioc.core.minari_io import from_minari, to_minari
from mixioc.core.model import load
from mixioc.experiments import pendulum as pendulum_experiment
from mixioc.tasks import pendulum as pendulum_task

PENDULUM_SYSTEMS = {"pendulum": True, "pendulum-unbounded": False}
"""The pendulum task's systems (keys of `mixioc.SYSTEMS`) -> whether the torque is bounded."""
TASKS = {"pendulum": PENDULUM_SYSTEMS}
MUJOCO_TASKS = ("hopper", "walker2d")
"""Tasks the CLI can make demonstrations for, evaluate on and reproduce -> their systems."""

NO_JAX_CACHE = "MIXIOC_NO_JAX_CACHE"
"""Environment variable; when set, JAX's persistent compilation cache is left off."""


# --- argument types ------------------------------------------------------------------------------


def _checked(convert, accept, what: str):
    """An argparse type: `convert` the text, then refuse values `accept` rejects."""

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            value = None
        if value is None or not accept(value):  # NaN fails every comparison, so is refused
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    return parse


_positive_int = _checked(int, lambda value: value >= 1, "a positive integer")
_fraction = _checked(float, lambda value: 0.0 <= value <= 1.0, "a number in [0, 1]")
_seed = _checked(int, lambda value: value >= 0, "a non-negative integer")


def _list_of(item_type, what: str):
    """An argparse type for a comma-separated, non-empty list such as `25,50,100`."""

    def parse(text: str) -> tuple:
        items = [part.strip() for part in text.split(",") if part.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {what}")
        try:
            return tuple(item_type(part) for part in items)
        except (argparse.ArgumentTypeError, ValueError):
            raise argparse.ArgumentTypeError(
                f"expected a comma-separated list of {what}, got {text!r}") from None

    return parse


# --- `--set name=value` ------------------------------------------------------------------------

_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}


def _parse_value(name: str, field_type, text: str):
    """`text` as a value of `field_type` (float, int, bool, or a tuple of ints or strs)."""
    try:
        if field_type is bool:
            if text.lower() in _TRUE | _FALSE:
                return text.lower() in _TRUE
            raise ValueError
        if field_type in (int, float):
            return field_type(text)
        if typing.get_origin(field_type) is tuple:
            item_type = typing.get_args(field_type)[0]
            return tuple(item_type(part.strip()) for part in text.split(",") if part.strip())
    except ValueError:
        kind = getattr(field_type, "__name__", str(field_type))
        raise MixiocError(f"--set {name}={text}: expected a value of type {kind}") from None
    raise MixiocError(f"--set cannot parse values of {name} ({field_type})")


def parse_settings(assignments: list[str] | None) -> dict:
    """`["max_steps=200", "hidden=32,32"]` -> `{"max_steps": 200, "hidden": (32, 32)}`, each
    value parsed by the type of the `FitConfig` field of that name."""
    types = typing.get_type_hints(FitConfig)
    fields = [f.name for f in dataclasses.fields(FitConfig)]
    settings = {}
    for assignment in assignments or []:
        name, equals, text = assignment.partition("=")
        name = name.strip()
        if not equals:
            raise MixiocError(f"--set expects NAME=VALUE, got {assignment!r}")
        if name not in fields:
            raise MixiocError(f"unknown fit setting {name!r} in --set; choose from "
                              f"{', '.join(fields)}")
        settings[name] = _parse_value(name, types[name], text.strip())
    return settings


# --- the commands --------------------------------------------------------------------------------


def _expert(bounded: bool):
    """The sweep's expert (the HJB solution, cached on disk after its first solve)."""
    grid = pendulum_experiment.default_config(bounded=bounded).expert_grid
    return pendulum_task.solve_expert(bounded=bounded, grid=grid)


def mujoco_demos(args) -> Demonstrations:
    """One Fig. 2 cell's training pairs, from pools made once in the cache folder."""
    from mixioc.experiments import mujoco as mujoco_experiment

    if args.unbounded or args.mode != "rollout":
        raise MixiocError("--unbounded and --mode: for the pendulum only")
    config = mujoco_experiment.default_config(args.task)
    actor, _ = mujoco_experiment.mujoco.load_expert(args.task)
    folder = pendulum_task.default_cache_dir() / "mujoco" / args.task
    folder.mkdir(parents=True, exist_ok=True)
    pools = mujoco_experiment.load_or_make_pools(config, folder, actor)
    demos = mujoco_experiment.draw(pools, args.pairs, args.suboptimal_fraction, args.seed,
                                   config.sampling)
    return dataclasses.replace(demos, metadata={
        **demos.metadata, "task": args.task, "n_pairs": args.pairs, "seed": args.seed,
        "sampling": config.sampling})


def demos_command(args) -> int:
    """Write the demonstration set of one sweep cell (fraction, N, seed)."""
    if args.task in MUJOCO_TASKS:
        demos = mujoco_demos(args)
        demos.save(args.out)
        if args.minari is not None:
            to_minari(demos, args.minari)
            print(f"exported as the local Minari dataset {args.minari}")
        print(f"wrote {args.out}: {demos.n} pairs ({demos.n_optimal} optimal from the expert, "
              f"{demos.n_suboptimal} sub-optimal from falls), {args.task}, seed {args.seed}")
        return 0
    config = pendulum_experiment.default_config(bounded=not args.unbounded, mode=args.mode)
    expert = _expert(config.bounded)
    demos = pendulum_experiment.demonstrations(expert, config, args.suboptimal_fraction,
                                               args.pairs, args.seed)
    # The seed and N are not in the arrays; recording them lets `fit` default to the sweep's seed.
    demos = dataclasses.replace(demos, metadata={**demos.metadata, "n_pairs": args.pairs,
                                                 "seed": args.seed})
    demos.save(args.out)
    if args.minari is not None:
        to_minari(demos, args.minari)
        print(f"exported as the local Minari dataset {args.minari}")
    task = "bounded" if config.bounded else "unbounded"
    print(f"wrote {args.out}: {demos.n} pairs ({demos.n_optimal} optimal, "
          f"{demos.n_suboptimal} sub-optimal by {config.mode}), pendulum ({task} torque), "
          f"seed {args.seed}")
    return 0


def _system_of(metadata: dict) -> str | None:
    """The registered system a demonstration file says it was made on, if it says."""
    task = metadata.get("task")
    systems = TASKS.get(task) if isinstance(task, str) else None
    if systems is None or "bounded" not in metadata:
        return None
    return next((name for name, bounded in systems.items()
                 if bounded == bool(metadata["bounded"])), None)


def _read_demonstrations(args) -> Demonstrations:
    """Our npz file, or with --minari a local Minari dataset, split by the quality rule."""
    if not args.minari:
        if args.optimal_episodes is not None or args.optimal_return_quantile is not None:
            raise MixiocError("--optimal-episodes and --optimal-return-quantile need --minari")
        return Demonstrations.load(args.demos)
    rule = None
    if args.optimal_episodes is not None and args.optimal_return_quantile is not None:
        raise MixiocError("give one of --optimal-episodes and --optimal-return-quantile")
    if args.optimal_episodes is not None:
        rule = {"episodes": list(args.optimal_episodes)}
    elif args.optimal_return_quantile is not None:
        rule = {"return_quantile": args.optimal_return_quantile}
    return from_minari(args.demos, rule)


def fit_command(args) -> int:
    """Fit one model on a demonstration file (or a local Minari dataset) and save it."""
    demos = _read_demonstrations(args)
    if args.system not in SYSTEMS:
        raise MixiocError(f"unknown system {args.system!r}; choose from {', '.join(SYSTEMS)}")
    if args.method not in METHODS:
        raise MixiocError(f"unknown method {args.method!r}; choose from {', '.join(METHODS)}")
    if args.system in PENDULUM_SYSTEMS:
        sweep = pendulum_experiment.default_config(bounded=PENDULUM_SYSTEMS[args.system])
        config = sweep.fit_config(args.method)
    else:
        config = FitConfig()
    config = config.replace(**parse_settings(args.set))
    made_on = _system_of(demos.metadata)
    if made_on is not None and made_on != args.system:
        print(f"mixioc: warning: {args.demos} was made on {made_on}, fitting on {args.system}",
              file=sys.stderr)
    recorded = demos.metadata.get("seed")
    seed = args.seed if args.seed is not None else recorded if isinstance(recorded, int) else 0
    model = fit(SYSTEMS[args.system](), demos, args.method, seed=seed, config=config)
    model.save(args.out)
    info = model.info
    loss = f", loss {info['loss']:.4g}" if "loss" in info else ""
    print(f"fit {args.method} on {demos.n} pairs ({args.system}, seed {seed}): "
          f"{info['steps']} steps{loss}, {info['fit_seconds']:.1f} s; wrote {args.out}")
    return 0


def evaluate_command(args) -> int:
    """Average return of a saved model on the sweep's test starts, and its normalised score."""
    model = load(args.model)
    name = model.system.name
    task = next((task for task, systems in TASKS.items() if name in systems), None)
    if task is None:
        tasks = ", ".join(f"{t} (systems {', '.join(s)})" for t, s in TASKS.items())
        raise MixiocError(f"{args.model} was fit on system {name!r}, which no task simulates; "
                          f"evaluate runs the registered tasks: {tasks}")
    bounded = PENDULUM_SYSTEMS[name]
    expert = _expert(bounded)
    returns = pendulum_task.evaluate(model.policy_fn(), jax.random.key(args.seed_key),
                                     args.episodes, bounded)
    refs = pendulum_experiment.references(expert, args.episodes, bounded, key=args.seed_key)
    mean, std = float(np.mean(returns)), float(np.std(returns))
    spread = refs["expert"]["mean"] - refs["random"]["mean"]
    score = (mean - refs["random"]["mean"]) / spread
    if args.json:
        print(json.dumps({"model": str(args.model), "method": model.method, "system": name,
                          "episodes": args.episodes, "seed_key": args.seed_key,
                          "mean_return": mean, "std_return": std, "normalized_score": score,
                          "references": refs}, indent=2))
        return 0
    print(f"{model.method} on {name}, {args.episodes} episodes from start key {args.seed_key}:")
    print(f"  return {mean:.1f} ± {std:.1f}, normalised score {score:.3f}")
    print(f"  expert {refs['expert']['mean']:.1f} ± {refs['expert']['std']:.1f}, "
          f"random {refs['random']['mean']:.1f} ± {refs['random']['std']:.1f}, "
          f"zero torque {refs['zero']['mean']:.1f} ± {refs['zero']['std']:.1f}")
    return 0


def _default_out(args) -> Path:
    name = args.task + ("-quick" if args.quick else "") + ("-unbounded" if args.unbounded else "")
    if args.mode not in (None, "rollout"):
        name += f"-{args.mode}"
    if args.ablation is not None:
        name += f"-ablation-{args.ablation}"
    return Path("runs") / name


def reproduce_mujoco(args) -> int:
    """Run (or resume) Fig. 2a and 2b on a MuJoCo task."""
    from mixioc.experiments import mujoco as mujoco_experiment

    pendulum_only = [flag for flag, value in (("--unbounded", args.unbounded),
                                              ("--ablation", args.ablation),
                                              ("--mode", args.mode)) if value]
    if pendulum_only:
        raise MixiocError(f"{', '.join(pendulum_only)}: for the pendulum only")
    config = mujoco_experiment.default_config(args.task, args.quick)
    overrides = {"n_pairs": args.n_pairs, "seeds": args.seeds, "methods": args.methods,
                 "return_fractions": args.suboptimal_fractions, "episodes": args.episodes,
                 "extended_pairs": args.extended_pairs}
    config = dataclasses.replace(config, **{k: tuple(v) if isinstance(v, list) else v
                                            for k, v in overrides.items() if v is not None})
    if args.max_steps is not None:
        config = dataclasses.replace(config, fit_overrides=config.fit_overrides + (
            ("max_steps", args.max_steps),))
    out = Path(args.out) if args.out is not None else _default_out(args)
    summary = mujoco_experiment.run(config, out, progress=not args.no_progress)
    print(mujoco_experiment.markdown_tables(summary))
    for path in ("dynamics.csv", "returns.csv", f"fig2a_{args.task}.png",
                 f"fig2b_{args.task}.png", "table.md"):
        print(out / path)
    return 0


def train_expert_command(args) -> int:
    """Train a MuJoCo expert with sbx CrossQ and write its actor."""
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                                       "intra_op_parallelism_threads=1")
    from mixioc.tasks.train_expert import train_expert

    result = train_expert(args.task, args.steps, args.work, args.out, args.seed,
                          args.eval_every, stop_at=args.stop_at)
    print(f"best validation return {result['best_return']:.0f} at step {result['best_step']}; "
          f"expert written to {result['expert']}")
    return 0


def reproduce_command(args) -> int:
    """Run (or resume) the Fig. 1 sweep and print where its results are."""
    if args.task in MUJOCO_TASKS:
        return reproduce_mujoco(args)
    if args.methods is not None:
        unknown = [m for m in args.methods if m not in METHODS]
        if unknown:
            raise MixiocError(f"unknown method(s) {', '.join(unknown)}; choose from "
                              f"{', '.join(METHODS)}")
    overrides = {"n_pairs": args.n_pairs, "seeds": args.seeds, "methods": args.methods,
                 "suboptimal_fractions": args.suboptimal_fractions, "episodes": args.episodes,
                 "mode": args.mode}
    overrides = {name: value for name, value in overrides.items() if value is not None}
    config = pendulum_experiment.default_config(args.quick, not args.unbounded, args.ablation,
                                                **overrides)
    if args.max_steps is not None:
        config = dataclasses.replace(config, fit=config.fit.replace(max_steps=args.max_steps))
    out = Path(args.out) if args.out is not None else _default_out(args)
    summary = pendulum_experiment.run_sweep(config, out, progress=not args.no_progress)
    print(pendulum_experiment.markdown_table(summary))
    for path in ("results.csv", "fig1_pendulum.png", "table.md"):
        print(out / path)
    return 0


def search_command(args) -> int:
    """Choose every method's hyper-parameters on validation episodes and record them."""
    if args.task in MUJOCO_TASKS:
        from mixioc.experiments import mujoco as mujoco_experiment

        if args.unbounded or args.ablation:
            raise MixiocError("--unbounded and --ablation: for the pendulum only")
        config = mujoco_experiment.default_config(args.task)
        record = args.out or mujoco_experiment.CHOSEN_HYPERPARAMETERS
        result = mujoco_experiment.search(config, Path("runs") / f"{args.task}-search",
                                          progress=not args.no_progress, record=record)
        for method, chosen in result["chosen"].items():
            print(f"{method}: " + ", ".join(f"{k}={v:g}" for k, v in chosen.items()))
        print(f"search took {result['seconds']:.0f} s; recorded in {record}")
        return 0
    result = pendulum_experiment.run_search(bounded=not args.unbounded, path=args.out,
                                            progress=not args.no_progress,
                                            ablation=args.ablation)
    for method, chosen in result["chosen"].items():
        settings = ", ".join(f"{k}={v:g}" for k, v in chosen.items())
        print(f"{method}: {settings}")
    print(f"search took {result['seconds']:.0f} s; recorded in "
          f"{args.out or pendulum_experiment.CHOSEN_HYPERPARAMETERS}")
    return 0


# --- the parser ----------------------------------------------------------------------------------


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the descriptions' line breaks and shows every default that is not None/False."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        shown = default is not None and default is not False and default != argparse.SUPPRESS
        if shown and "%(default)" not in text and action.option_strings:
            text += " (default: %(default)s)"
        return text


def _joined(values) -> str:
    return ",".join(str(v) for v in values)


def build_parser() -> argparse.ArgumentParser:
    # The sweeps' settings, for the help texts.
    sweep, quick = (pendulum_experiment.default_config(quick=q) for q in (False, True))
    parser = argparse.ArgumentParser(
        prog="mixioc", formatter_class=_HelpFormatter,
        description="Inverse optimal control from demonstrations of mixed quality (IOCfDMQ).\n"
                    "Make demonstrations, fit and evaluate models, and reproduce Fig. 1.",
        epilog="Compiled programs are cached in $MIXIOC_CACHE/jax (default ~/.cache/mixioc/jax);\n"
               f"set {NO_JAX_CACHE}=1 to turn that off.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    demos = commands.add_parser(
        "demos", formatter_class=_HelpFormatter, help="write a demonstration set of a task",
        description="Write the demonstrations of one cell of the Fig. 1 sweep: N pairs, a\n"
                    "fraction of them sub-optimal (u = -u*), drawn from the expert's rollouts.\n"
                    "The same (fraction, N, seed) gives exactly the set the sweep fits on.")
    demos.add_argument("task", choices=sorted(TASKS) + sorted(MUJOCO_TASKS), help="the task")
    demos.add_argument("--pairs", type=_positive_int, required=True, metavar="N",
                       help="number of state-control pairs, optimal plus sub-optimal")
    demos.add_argument("--suboptimal-fraction", type=_fraction, required=True, metavar="F",
                       help="fraction of the pairs that are sub-optimal, in [0, 1]")
    demos.add_argument("--seed", type=_seed, default=0, help="seed of the draw")
    demos.add_argument("--out", required=True, metavar="FILE", help="npz file to write")
    demos.add_argument("--mode", choices=("rollout", "label-flip"), default="rollout",
                       help="sub-optimal pairs along rollouts of the flipped policy, or flipped "
                            "controls at expert states")
    demos.add_argument("--unbounded", action="store_true",
                       help="unbounded torque (default: torque in [-2, 2])")
    demos.add_argument("--minari", metavar="ID",
                       help="also export the set as a local Minari dataset with this id, "
                            "e.g. mixioc/pendulum-v0 (under $MINARI_DATASETS_PATH)")
    demos.set_defaults(run=demos_command)

    fitting = commands.add_parser(
        "fit", formatter_class=_HelpFormatter, help="fit a model on a demonstration file",
        description="Fit one model and save it. On a pendulum system the fit starts from the\n"
                    "sweep's settings for the method, so its numbers match the sweep's;\n"
                    "--set changes any FitConfig field, e.g. --set max_steps=2000 "
                    "--set hidden=32,32.")
    fitting.add_argument("demos", metavar="FILE",
                         help="demonstration file (npz), or with --minari a dataset id")
    fitting.add_argument("--minari", action="store_true",
                         help="FILE is a local Minari dataset id (under $MINARI_DATASETS_PATH)")
    fitting.add_argument("--optimal-episodes", type=_list_of(_seed, "non-negative integers"),
                         metavar="ID,...", help="with --minari: these episodes are optimal, "
                         "the rest sub-optimal (default: the dataset's own labels)")
    fitting.add_argument("--optimal-return-quantile", type=float, metavar="Q",
                         help="with --minari: episodes whose return is at or above the "
                              "Q-quantile are optimal")
    fitting.add_argument("--system", required=True, metavar="NAME",
                         help=f"the system, one of: {', '.join(SYSTEMS)}")
    fitting.add_argument("--method", default="iocfdmq", metavar="M",
                         help=f"one of: {', '.join(METHODS)}")
    fitting.add_argument("--out", required=True, metavar="MODEL", help="npz file to write")
    fitting.add_argument("--seed", type=_seed, default=None,
                         help="seed of the network initialisation (default: the seed recorded "
                              "in the demonstration file, as the sweep uses, else 0)")
    fitting.add_argument("--set", action="append", metavar="NAME=VALUE",
                         help="override a FitConfig field; repeatable; tuples comma-separated")
    fitting.set_defaults(run=fit_command)

    evaluating = commands.add_parser(
        "evaluate", formatter_class=_HelpFormatter, help="evaluate a saved model on its task",
        description="Run a saved model's policy on the sweep's test starts and print its\n"
                    "average return and normalised score (return - random) / (expert - random),\n"
                    "with expert and random returns measured with the same start key.")
    evaluating.add_argument("model", metavar="MODEL", help="model file written by `mixioc fit`")
    evaluating.add_argument("--episodes", type=_positive_int, default=100,
                            help="test episodes of 200 steps")
    evaluating.add_argument("--seed-key", type=_seed, default=pendulum_experiment.TEST_KEY,
                            metavar="K", help="seed of the start states (the sweep's test key)")
    evaluating.add_argument("--json", action="store_true", help="print a JSON object")
    evaluating.set_defaults(run=evaluate_command)

    reproduce = commands.add_parser(
        "reproduce", formatter_class=_HelpFormatter, help="reproduce Fig. 1 (resumable)",
        description="Run the Fig. 1 sweep: every (method, mix, N, seed) fit, evaluated on the\n"
                    "test episodes; writes results.csv, fig1_pendulum.png and table.md. An\n"
                    "interrupted run resumes from its finished cells when started again.\n"
                    "Unset options take the full sweep's defaults, or with --quick a smaller\n"
                    f"sweep's (N {_joined(quick.n_pairs)}; seeds {_joined(quick.seeds)}; "
                    f"fractions {_joined(quick.suboptimal_fractions)}; {quick.episodes} "
                    "episodes).")
    reproduce.add_argument("task", choices=sorted(TASKS) + sorted(MUJOCO_TASKS),
                           help="the task (hopper and walker2d: Fig. 2a and 2b)")
    reproduce.add_argument("--quick", action="store_true", help="a smaller sweep (see above)")
    reproduce.add_argument("--out", metavar="DIR",
                           help="output folder (default: runs/pendulum, with -quick, -unbounded "
                                "and -label-flip suffixes)")
    reproduce.add_argument("--unbounded", action="store_true", help="unbounded torque")
    reproduce.add_argument("--ablation", choices=sorted(pendulum_experiment.ABLATIONS),
                           help="IOCfDMQ (and for some, IOCfOD) with one setting changed: a part "
                                "switched off, the raw loss, or a state-box normaliser (see "
                                "ABLATIONS in mixioc/experiments/pendulum.py)")
    reproduce.add_argument("--mode", choices=("rollout", "label-flip"),
                           help="how sub-optimal pairs are made (default: rollout)")
    reproduce.add_argument("--n-pairs", type=_list_of(_positive_int, "positive integers"),
                           metavar="N,...",
                           help=f"numbers of pairs (default: {_joined(sweep.n_pairs)})")
    reproduce.add_argument("--seeds", type=_list_of(_seed, "non-negative integers"),
                           metavar="S,...", help=f"seeds (default: {_joined(sweep.seeds)})")
    reproduce.add_argument("--methods", type=_list_of(str, "methods"), metavar="M,...",
                           help=f"methods (default: all, {_joined(sweep.methods)})")
    reproduce.add_argument("--suboptimal-fractions", metavar="F,...",
                           type=_list_of(_fraction, "numbers in [0, 1]"),
                           help="sub-optimal fractions for iocfdmq and label-blind "
                                f"(default: {_joined(sweep.suboptimal_fractions)})")
    reproduce.add_argument("--episodes", type=_positive_int, metavar="E",
                           help=f"test episodes per fit (default: {sweep.episodes})")
    reproduce.add_argument("--extended-pairs", type=_list_of(_positive_int, "positive integers"),
                           metavar="N,...", help="hopper/walker2d: further N for Fig. 2b")
    reproduce.add_argument("--max-steps", type=_positive_int, metavar="K",
                           help=f"most optimiser steps per fit (default: {sweep.fit.max_steps})")
    reproduce.add_argument("--no-progress", action="store_true", help="no progress bar")
    reproduce.set_defaults(run=reproduce_command, resumable=True)

    training = commands.add_parser(
        "train-expert", formatter_class=_HelpFormatter,
        help="train a MuJoCo expert (needs the 'experts' extra)",
        description="Train an sbx CrossQ expert on Hopper-v5 or Walker2d-v5, keep the best\n"
                    "actor by validation return and write it where `reproduce` finds it.\n"
                    "Resumes from its checkpoint in --work when started again.")
    training.add_argument("task", choices=sorted(MUJOCO_TASKS), help="the task")
    training.add_argument("--steps", type=_positive_int, default=250_000,
                          help="environment steps in all")
    training.add_argument("--work", metavar="DIR", help="checkpoints (default: runs/experts/TASK)")
    training.add_argument("--out", metavar="FILE",
                          help="the expert file (default: the shipped one)")
    training.add_argument("--seed", type=_seed, default=0, help="training seed")
    training.add_argument("--eval-every", type=_positive_int, default=10_000,
                          help="steps between validation evaluations")
    training.add_argument("--stop-at", type=float, metavar="RETURN",
                          help="end once a validation return reaches this")
    training.set_defaults(run=train_expert_command, resumable=True)

    searching = commands.add_parser(
        "search", formatter_class=_HelpFormatter, help="choose hyper-parameters (validation)",
        description="Brute-force search of each method's hyper-parameters, scored by the mean\n"
                    "return on validation start states that the test episodes never use, with\n"
                    "demonstration seeds the sweep never uses. `reproduce` reads the choices.")
    searching.add_argument("task", choices=sorted(TASKS) + sorted(MUJOCO_TASKS),
                           help="the task")
    searching.add_argument("--unbounded", action="store_true", help="unbounded torque")
    searching.add_argument("--ablation", choices=sorted(pendulum_experiment.ABLATIONS),
                           help="search only the ablation's methods, with its settings fixed; "
                                "`reproduce --ablation` then uses these choices")
    searching.add_argument("--out", metavar="FILE",
                           help="where to record the choices (default: the package's "
                                "pendulum_hyperparameters.json or mujoco_hyperparameters.json)")
    searching.add_argument("--no-progress", action="store_true", help="no progress bar")
    searching.set_defaults(run=search_command)
    return parser


def enable_compilation_cache() -> None:
    """JAX's persistent compilation cache in <default_cache_dir()>/jax, so a second run of a
    command skips most compilation; off when $MIXIOC_NO_JAX_CACHE is set."""
    if os.environ.get(NO_JAX_CACHE):
        return
    jax.config.update("jax_compilation_cache_dir", str(pendulum_task.default_cache_dir() / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def main(argv: list[str] | None = None) -> int:
    """Run the command line `argv` (default `sys.argv[1:]`); returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help (0) or a usage error (2)
        return stop.code if isinstance(stop.code, int) else 2
    try:
        enable_compilation_cache()
        return args.run(args)
    except (MixiocError, OSError) as error:  # OSError: an unwritable --out, for one
        print(f"mixioc: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if getattr(args, "resumable", False):
            print("mixioc: interrupted; run the same command again to resume from the finished "
                  "cells", file=sys.stderr)
        else:
            print("mixioc: interrupted; nothing was written; run the same command again to "
                  "resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
