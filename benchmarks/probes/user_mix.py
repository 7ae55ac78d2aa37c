"""Which path by which a user's random-policy episodes reach a fit costs IOCfDMQ against IOCfOD?

Issue 30's recipe, through the library calls that `mixioc record`, `mixioc fit --env` and
`mixioc evaluate` make: 10 episodes of the shipped expert driven with action noise 0.3
(labelled optimal, clean controls kept) and 100 uniformly random episodes (labelled
sub-optimal), recorded anew for every seed (`files`: one draw of the files per seed, as a
sweep draws its pairs, since one draw decides much). Each variant fits every seed on its own
files (its dynamic network learned from every transition of both files with that seed, as
the CLI learns it), all seeds in one vmapped program, and scores each fit over the test episodes,
normalised by the expert and the random policy on the same episodes. The fit is told
the gymnasium id alone (`--env Hopper-v5`, not the task `hopper`), as a user's is, so it
starts from FitConfig's defaults and the identity R. It also reports the
policy error at 3 clean expert episodes (seeds 5000...) held out from everything, and the
share of each fit's sub-optimal pairs that its hinge still reaches (`hinge_active`).
`--optimal-episodes 2 --random-episodes 300` is the issue's few-optimal case; with
`--sub-expert-noise 1.0` its sub-optimal episodes are a noisier expert's.

A variant is a method, the files it is given, and FitConfig changes on top of the library's
defaults (as `mixioc fit --env` applies them; `VARIANTS`). Variants are paired by seed: one
seed's dynamic network is the same network wherever the same files train it. Beside the
score: the policy error at the held-out expert states, and the fit's G (the refined one of
a joint fit) against the simulator's at 100 of them, relative
(`dynamics_table.control_matrix_error`).

    .venv/bin/python benchmarks/probes/user_mix.py [--env Hopper-v5] [--expert hopper]
        [--seeds 0-4] [--optimal-episodes 10] [--random-episodes 100]
        [--episodes 10] [--variants NAME,...] [--out runs/user-mix]

Writes `OUT/ENV/rows.csv` (one row per variant and seed, appended atomically as variants
finish, so an interrupted run resumes) and `OUT/ENV/meta.json` (the command, the commit,
whether the library had uncommitted changes, the date and the CPU), and prints the table.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import subprocess
import sys
import time
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from mixioc.core.batched import fit_stack
from mixioc.core.chain import PolicyChain
from mixioc.core.data import Demonstrations
from mixioc.core.dynamics import DynamicsConfig, fit_dynamics_many
from mixioc.core.io import atomic_write_text
from mixioc.core.methods import get_method
from mixioc.core.trees import take
from mixioc.experiments.blocks import policy_errors
from mixioc.experiments.dynamics_table import control_matrix_error
from mixioc.experiments.paired import bootstrap_ci
from mixioc.experiments.protocols import MEASURED_SETTINGS, fit_defaults
from mixioc.experiments.records import cpu_model
from mixioc.tasks.episodes import evaluate, jax_policy, record_episodes
from mixioc.tasks.mujoco import simulator_control_matrix
from mixioc.tasks.registry import get_task

PAPER = {"squashed": False, "joint_dynamics": False}
"""The clipped policy on the separately learned G: the library's defaults before issue 30."""
MEASURED = dict(MEASURED_SETTINGS)
"""Every setting as the recorded sweeps ran (and the library defaulted to) before issue 30."""

VARIANTS = {
    # name: (method, files, FitConfig changes on top of the library's defaults)
    "bc": ("bc", "both", {}),
    "bc-tuned": ("bc-tuned", "both", {}),
    "bc-all": ("bc-all", "both", {}),
    "iocfod": ("iocfod", "both", {}),
    "iocfdmq": ("iocfdmq", "both", {}),
    "iocfdmq-l0": ("iocfdmq", "both", {"lambda_minus": 0.0}),
    "iocfdmq-m1": ("iocfdmq", "both", {"margin": 1.0}),
    "iocfdmq-l1": ("iocfdmq", "both", {"lambda_minus": 1.0}),
    "iocfdmq-l0.01-m1": ("iocfdmq", "both", {"lambda_minus": 0.01, "margin": 1.0}),
    "iocfdmq-l1-m1": ("iocfdmq", "both", {"lambda_minus": 1.0, "margin": 1.0}),
    "dwbc": ("dwbc", "both", {}),
    "iswbc": ("iswbc", "both", {}),
    "dwbc-opt": ("dwbc", "optimal", {}),
    "bc-256": ("bc", "both", {"hidden": (256, 256), "bc_activations": ("relu", "relu")}),
    "iocfod-256": ("iocfod", "both", {"hidden": (256, 256), "activations": ("tanh", "cosh")}),
    "iocfdmq-256": ("iocfdmq", "both", {"hidden": (256, 256), "activations": ("tanh", "cosh")}),
    "iocfod-opt": ("iocfod", "optimal", {}),
    "iocfod-paper": ("iocfod", "both", PAPER),
    "iocfdmq-paper": ("iocfdmq", "both", MEASURED),
    "iocfod-before": ("iocfod", "both", {**MEASURED, "squashed": True, "joint_dynamics": True}),
    "iocfdmq-before": ("iocfdmq", "both", {**MEASURED, "squashed": True,
                                            "joint_dynamics": True}),
    "iocfod-6k": ("iocfod", "both", {"max_steps": 6000}),
    "iocfdmq-6k": ("iocfdmq", "both", {"max_steps": 6000}),
    "bc-6k": ("bc", "both", {"max_steps": 6000}),
    "iocfod-ens5": ("iocfod", "both", {}),
    "iocfdmq-ens5": ("iocfdmq", "both", {}),
    "bc-ens5": ("bc", "both", {}),
}
"""`dwbc-opt`: DWBC given the optimal file alone, where its weights are one constant and it
is behaviour cloning by the tanh-Gaussian likelihood on its larger networks (what the
discriminator adds is `dwbc` minus `dwbc-opt`). `-256`: the network two layers of 256 (BC's
with ReLU, as DWBC's), the rest as the defaults. `-paper`: as a user's defaults gave before
issue 30; `-before`: the squashed joint fit
with the rest as before (issue 30's table's rows with both settings; IOCfOD's dynamics there
read its D+ transitions and the D- ones only through the separate fit, as they did). `-6k`:
6,000 optimiser steps instead of 2,000 (every fit of the defaults runs to its step budget;
the cosine schedule then decays over the longer budget). `-ens5`: five fits of each draw
(initialisation seeds s, s + 1000, ..., on the draw's one dynamic network), deployed as the
mean of their controls (`MEMBERS`); its G error is the first member's."""

MEMBERS = {"iocfod-ens5": 5, "iocfdmq-ens5": 5, "bc-ens5": 5}
"""Variants deployed as the mean control of this many fits of each draw."""


class Ensemble(eqx.Module):
    """A stack of `members` x draws fits (member-major) as one policy per draw: each draw's
    states go to all its members, and the controls are averaged."""

    stacked: eqx.Module
    members: int = eqx.field(static=True)

    @property
    def count(self) -> int:
        return self.stacked.count // self.members

    def __call__(self, states):
        out = self.stacked(jnp.concatenate([states] * self.members))
        return out.reshape(self.members, states.shape[0], -1).mean(axis=0)


def _seeds(text: str) -> list[int]:
    if "-" in text:
        low, high = text.split("-")
        return list(range(int(low), int(high) + 1))
    return [int(s) for s in text.split(",")]


SIZES = {"Hopper-v5": (3000, 2000), "Walker2d-v5": (8000, 2000)}
"""(optimal, sub-optimal) pairs: each seed's files, trimmed to one size so that every seed's
fit stacks into one program: the first pairs of its 10 noisy expert episodes (Hopper's run
about 320 steps each, Walker2d's mostly all 1000), and whole random episodes (the last one
cut to fit, keeping its end)."""
G_STATES = slice(0, None, 30)
"""The held-out expert states at which G is compared with the simulator's (every 30th)."""


def files(expert_task, work: Path, seeds, sizes, counts=(10, 100),
          sub_noise: float | None = None) -> tuple[dict, Demonstrations]:
    """({seed: (optimal, sub-optimal)}, held-out clean expert), recorded once into `work`:
    seed s records `counts` = (K, M) noisy expert episodes from reset seed 1000 + 10 s and
    random ones from 2000 + 100 s (at (10, 100), seed 0's are issue 30's optimal file and
    seeds; fewer expert episodes are the first of the same), both trimmed to `sizes`, or with
    `sizes` None to the fewest pairs any seed recorded (rounded down to 10). With
    `sub_noise`, the sub-optimal episodes are the expert's driven with that action noise
    (labelled with the executed controls, as `mixioc record --label suboptimal --noise`
    labels them) instead of uniformly random ones."""
    work.mkdir(parents=True, exist_ok=True)
    expert = jax_policy(expert_task.load_expert())
    env = expert_task.env_id

    def kept(path, make):
        if not path.is_file():
            make().save(path)
        return Demonstrations.load(path)

    held = kept(work / "held.npz", lambda: record_episodes(env, expert, 3, seed=5000))
    k, m = counts
    tag = ("", "") if counts == (10, 100) else (str(k), str(m))
    if sub_noise is not None:
        tag = (tag[0], f"{m}-noise{sub_noise:g}")
    recorded = {}
    for s in seeds:
        opt = kept(work / f"opt{tag[0]}-{s}.npz", lambda s=s: record_episodes(
            env, expert, k, seed=1000 + 10 * s, optimal=True, noise=0.3))
        sub = kept(work / f"sub{tag[1]}-{s}.npz", lambda s=s: record_episodes(
            env, None if sub_noise is None else expert, m, seed=2000 + 100 * s,
            optimal=False, noise=sub_noise or 0.0))
        recorded[s] = (opt, sub)
    if sizes is None:
        sizes = tuple(10 * (min(pair[i].n for pair in recorded.values()) // 10)
                      for i in (0, 1))
    n_opt, n_sub = sizes
    drawn = {}
    for s, (opt, sub) in recorded.items():
        if opt.n < n_opt or sub.n < n_sub:
            raise SystemExit(f"seed {s}: {opt.n} optimal, {sub.n} sub-optimal pairs recorded; "
                             f"the probe keeps {n_opt} and {n_sub}")
        # whole random episodes from the last, the first one cut to fit (its end kept)
        drawn[s] = (opt.subset(np.arange(n_opt)), sub.subset(np.arange(sub.n - n_sub, sub.n)))
    return drawn, held


def run_variant(task, name, drawn, held, seeds, episodes, refs, dynamics_cache, true_g):
    method, which, changes = VARIANTS[name]
    demos = [drawn[s][0] if which == "optimal" else Demonstrations.concatenate(list(drawn[s]))
             for s in seeds]
    config = fit_defaults(task, method).replace(**changes)
    started = time.perf_counter()
    systems = None
    if get_method(method).trainer.reads_dynamics:
        key = (which, tuple(seeds))
        if key not in dynamics_cache:  # every transition of the files, one net per seed
            models = fit_dynamics_many(demos, seeds, DynamicsConfig(), task.periods)
            dynamics_cache[key] = [take(models, i).as_system(
                task.control_cost, task.tau, task.control_bounds, dt=task.dt, name=task.name)
                for i in range(len(seeds))]
        systems = dynamics_cache[key]
    else:
        systems = task.nominal_system()
    members = MEMBERS.get(name, 1)
    fit_seeds = [s + 1000 * m for m in range(members) for s in seeds]
    stacked, info = fit_stack(systems * members if isinstance(systems, list) else systems,
                              demos * members, [method] * len(fit_seeds), fit_seeds,
                              [config] * len(fit_seeds))
    fitted = time.perf_counter() - started
    policy = stacked if members == 1 else Ensemble(stacked, members)
    returns = task.evaluate(None, [policy], episodes)
    scores = (returns.mean(axis=1) - refs["random"]) / (refs["expert"] - refs["random"])
    errors = policy_errors([policy], held)
    active = [float("nan")] * len(seeds)
    if which == "both" and get_method(method).trainer.reads_dynamics:  # the IOC fits: where
        # the hinge still pulls at the fit's end (for IOCfOD, where it would)
        active = hinge_active([policy], [drawn[s] for s in seeds], config.margin)
    g_errors = [float("nan")] * len(seeds)
    if stacked.per_fit:  # each fit's own (learned, perhaps refined) dynamic network
        states = held.states[G_STATES]
        g_errors = [control_matrix_error(take(stacked.system, i).dynamics, true_g, states)
                    for i in range(len(seeds))]
    return [{"variant": name, "seed": s, "score": float(scores[i]),
             "policy_error": float(errors[i]), "g_error": g_errors[i],
             "hinge_active": float(active[i]),
             "steps": info[i]["steps"], "fit_seconds": round(fitted / len(seeds), 2)}
            for i, s in enumerate(seeds)]


def hinge_active(policies, drawn, margin: float) -> list[float]:
    """Per fit, the share of its sub-optimal pairs within the hinge's margin of its policy:
    ||u - pi(x)||^2 / c^2 < margin, with pi the control the closed loop applies (the squashed
    policy's L- distance) and c the RMS optimal control (the fit's control scale, from D+).
    A share near zero means L- no longer pulls at the fit: its D- is spent."""
    states = np.concatenate([sub.states for _, sub in drawn])
    controls = np.asarray(PolicyChain(tuple(policies))(jnp.asarray(states, jnp.float32)))
    shares, start = [], 0
    for opt, sub in drawn:
        scale2 = float(np.mean(np.square(opt.controls)))
        distance = np.sum((controls[start:start + sub.n] - sub.controls) ** 2, axis=-1) / scale2
        shares.append(float(np.mean(distance < margin)))
        start += sub.n
    return shares


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="Hopper-v5",
                        help="what the fit is told (a gymnasium id: the user's view)")
    parser.add_argument("--expert", default="hopper", help="the task whose expert records")
    parser.add_argument("--seeds", type=_seeds, default=list(range(5)))
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--optimal-episodes", type=int, default=10,
                        help="noisy expert episodes per draw (the first of the 10)")
    parser.add_argument("--random-episodes", type=int, default=100,
                        help="sub-optimal episodes per draw (random-policy ones by default)")
    parser.add_argument("--sub-expert-noise", type=float, default=None, metavar="STD",
                        help="the sub-optimal episodes are the expert's at this action noise")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--out", type=Path, default=Path("runs/user-mix"))
    args = parser.parse_args()
    task, expert = get_task(args.env), get_task(args.expert)
    if expert.env_id != task.env_id:
        raise SystemExit(f"{args.expert} runs {expert.env_id}, not {task.env_id}")
    work = args.out / task.name
    counts = (args.optimal_episodes, args.random_episodes)
    sizes = SIZES[task.env_id] if counts == (10, 100) and args.sub_expert_noise is None else None
    drawn, held = files(expert, work, args.seeds, sizes, counts, args.sub_expert_noise)
    sizes = (next(iter(drawn.values()))[0].n, next(iter(drawn.values()))[1].n)
    expert_returns = evaluate(task.env_id, jax_policy(expert.load_expert()), args.episodes,
                              task.first_seed())
    random_returns = evaluate(task.env_id, None, args.episodes, task.first_seed())
    refs = {"expert": float(expert_returns.mean()), "random": float(random_returns.mean())}
    print(f"{task.name}: {sizes[0]} optimal pairs, {sizes[1]} sub-optimal; expert "
          f"{refs['expert']:.0f}, random {refs['random']:.0f}; CPU {cpu_model()}", flush=True)
    table = work / "rows.csv"
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    atomic_write_text(work / "meta.json", json.dumps(
        {"command": " ".join(sys.argv), "commit": commit, "dirty": bool(subprocess.run(
            ["git", "status", "--porcelain", "mixioc"], capture_output=True,
            text=True).stdout.strip()), "date": time.strftime("%Y-%m-%d %H:%M"),
         "cpu": cpu_model()}, indent=2) + "\n")
    rows = list(csv.DictReader(table.open())) if table.is_file() else []
    done = {(r["variant"], int(r["seed"])) for r in rows}
    cache: dict = {}
    true_g = simulator_control_matrix(task, held.states[G_STATES], held.controls[G_STATES])
    for name in args.variants.split(","):
        if name not in VARIANTS:
            raise SystemExit(f"unknown variant {name!r}; choose from {', '.join(VARIANTS)}")
        todo = [s for s in args.seeds if (name, s) not in done]
        if todo:
            rows += run_variant(task, name, drawn, held, todo, args.episodes, refs, cache,
                                true_g)
            text = io.StringIO()
            writer = csv.DictWriter(text, fieldnames=list(dict.fromkeys(
                key for row in rows for key in row)))
            writer.writeheader()
            writer.writerows(rows)
            atomic_write_text(table, text.getvalue())
        mine = [r for r in rows if r["variant"] == name and int(r["seed"]) in args.seeds]
        scores = np.array([float(r["score"]) for r in mine])
        errors = np.array([float(r["policy_error"]) for r in mine])
        g = np.array([float(r.get("g_error", "nan") or "nan") for r in mine])
        hinge = np.array([float(r.get("hinge_active", "nan") or "nan") for r in mine])
        print(f"{name:16s} mean {scores.mean():.2f}  per seed "
              f"{' '.join(f'{s:.2f}' for s in scores)}  policy error {errors.mean():.3f}  "
              f"G error {np.mean(g):.3f}  D- within margin {np.mean(hinge):.3f}  "
              f"({mine[-1]['fit_seconds']} s a fit)", flush=True)
    print("\npaired, per seed (mean [95% interval] ahead/behind):")
    for line in paired_lines(rows, set(args.seeds)):
        print("  " + line)


PAIRS = (("iocfdmq", "iocfod"), ("iocfdmq-l0", "iocfod"), ("iocfdmq-m1", "iocfod"),
         ("iocfdmq-l1", "iocfod"),
         ("iocfdmq-l0.01-m1", "iocfod"), ("iocfdmq-l1-m1", "iocfod"), ("iocfod", "iocfod-opt"),
         ("iocfod", "iocfod-paper"), ("iocfdmq", "iocfdmq-paper"), ("iocfdmq", "iocfdmq-before"),
         ("iocfdmq", "bc"), ("iocfdmq", "bc-tuned"), ("iocfdmq", "dwbc"), ("iocfdmq", "iswbc"),
         ("iocfod", "dwbc"), ("iocfod", "iswbc"), ("dwbc", "bc"), ("iswbc", "bc"),
         ("dwbc", "dwbc-opt"), ("dwbc-opt", "bc"), ("bc-256", "bc"), ("dwbc-opt", "bc-256"),
         ("iocfod-256", "iocfod"), ("iocfdmq-256", "iocfdmq"), ("iocfdmq-256", "iocfod-256"),
         ("iocfdmq-256", "dwbc-opt"), ("iocfod-6k", "iocfod"), ("iocfdmq-6k", "iocfdmq"),
         ("bc-6k", "bc"), ("iocfod-ens5", "iocfod"), ("iocfdmq-ens5", "iocfdmq"),
         ("bc-ens5", "bc"), ("iocfdmq-ens5", "iocfod-ens5"), ("iocfdmq-ens5", "bc-ens5"),
         ("iocfdmq-ens5", "dwbc-opt"))
"""The paired differences printed: what the labels add, what the random transitions add
through the dynamics, the new defaults against the old, IOCfDMQ against BC, and both IOC
methods against the discriminator-weighted cloning that a practitioner would pick for mixed
data (DWBC, ISW-BC: issue 32)."""


def paired_lines(rows, seeds) -> list[str]:
    """Per pair of variants both run: the mean paired difference of the scores over the
    seeds both have, its 95% BCa interval (`bootstrap_ci`), and the seeds ahead / behind."""
    scores: dict = {}
    for r in rows:
        if int(r["seed"]) in seeds:
            scores.setdefault(r["variant"], {})[int(r["seed"])] = float(r["score"])
    lines = []
    for a, b in PAIRS:
        if a not in scores or b not in scores:
            continue
        both = sorted(set(scores[a]) & set(scores[b]))
        d = np.array([scores[a][s] - scores[b][s] for s in both])
        low, high = bootstrap_ci(d)
        lines.append(f"{a} - {b}: {d.mean():+.3f} [{low:+.3f}, {high:+.3f}] "
                     f"{int(np.sum(d > 0))}/{int(np.sum(d < 0))} of {len(d)} seeds")
    return lines


if __name__ == "__main__":
    main()
