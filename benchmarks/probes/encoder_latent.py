"""Where the pendulum from pixels and range readings loses against the state: the latent's
probe, and the latent dynamics' G against the chain rule's.

For each sensor (and, for images, each pooling), on seed 0's draw of N pairs at the 90/10 mix
(the sweep's draw), it fits the encoder and then the dynamic network on z, as a sweep's
IOCfDMQ fit does, and prints (probes at the task's held-out expert and flipped states, the
rest at its held-out expert states):

- a linear probe's R^2 from z to cos theta, sin theta and theta_dot (`probe_r2`), and the
  same probe with the products of z's entries added (the speed sits in the latent as a
  difference of codes, phi'(theta) theta_dot dt, which only such a probe can read);
- the learned latent G_nu against the latent's true one-step G, d E(o(x_{t+1})) / d u_t at
  u_t = 0 (inside the torque clip, as the state's `step_control_matrix`) by the chain rule
  through the simulator's step, the renderer and the encoder (the relative RMS of the
  Frobenius error);
- the dynamic network's one-step error in z, relative to the size of z's increments;
- beside them, the state task's dynamic network on the same pairs: its G against the
  simulator's one-step G (what `pendulum-learned` reports).

for the encoder as the tasks fit it and as a plain autoencoder (`prediction_weight` 0), and
the IOCfDMQ and IOCfOD fits' normalised score on 50 validation episodes (the search's split;
the recorded pendulum settings; IOCfOD's encoder and dynamics learn from its optimal pairs
alone, as in a sweep).

    .venv/bin/python benchmarks/probes/encoder_latent.py [--n-pairs 400] [--seed 1000] \
        [--pools 2,4,8]

With `--configs NAME,...` it compares named image encoders (`pixel_configs`: pooled pixels,
with or without the frames' moments; `keypoint_configs`: learned keypoints) at each N of
`--n-pairs` (a list) and each seed of `--seeds`, a row per draw and one with their means, on
the plain images or (`--scene clutter`) on those with a disc of clutter in every frame:

    .venv/bin/python benchmarks/probes/encoder_latent.py --configs all --n-pairs 400,800 \
        --seeds 1000,1001
    .venv/bin/python benchmarks/probes/encoder_latent.py --scene clutter --n-pairs 800 \
        --seeds 1000 \
        --configs "moments,keypoints,keypoints without prediction"
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

import mixioc
from mixioc.core import encoder as enc
from mixioc.core.trees import stack
from mixioc.experiments.protocols import recorded_hyper
from mixioc.tasks import observations as obs
from mixioc.tasks import pendulum


def relative_g_error(learned, true) -> float:
    return float(np.sqrt(np.sum((learned - true) ** 2) / np.sum(true ** 2)))


def quadratic_probe(latents, targets) -> np.ndarray:
    products = np.einsum("ni,nj->nij", latents, latents).reshape(len(latents), -1)
    return enc.probe_r2(np.concatenate([latents, products], axis=1), targets)


def measure(task, expert, n_pairs, config, seed=0, fraction=0.1) -> dict:
    started = time.perf_counter()
    state_demos = pendulum.PendulumTask.demonstrations(task, expert, fraction, n_pairs, seed)
    demos = task.demonstrations(expert, fraction, n_pairs, seed)
    encoder = enc.fit_encoder(demos, seed=seed, config=config)
    latent = enc.encoded(encoder, demos)
    dynamics = mixioc.fit_dynamics(latent, seed=seed)
    seconds = time.perf_counter() - started

    observations, targets = task.probe_targets(expert)
    z = enc.encode(encoder, observations)
    held_out = pendulum.PendulumTask.held_out(task, expert)[0]
    states = jnp.asarray(held_out.states)
    controls = jnp.asarray(held_out.controls)

    def next_latent(state, control):
        return encoder(obs.observe(task.sensor, pendulum.step(state, control), task.size))

    true_g = np.asarray(jax.vmap(jax.jacobian(next_latent, argnums=1))(
        states, jnp.zeros_like(controls)))
    latents = jax.vmap(encoder)(obs.observe(task.sensor, states, task.size))
    learned_g = np.asarray(jax.vmap(dynamics.control_matrix)(latents))
    following = jax.vmap(next_latent)(states, controls)
    predicted = jax.vmap(dynamics.predict)(latents, controls)
    one_step = float(jnp.sqrt(jnp.mean((predicted - following) ** 2)
                              / jnp.mean((following - latents) ** 2)))

    scores = {}
    references = task.references(expert, 50, split="validation")
    hyper = dict(recorded_hyper(task))
    for method in ("iocfdmq", "iocfod"):
        pairs = demos if method == "iocfdmq" else demos.optimal_only()
        own = encoder if method == "iocfdmq" else enc.fit_encoder(pairs, seed=seed,
                                                                   config=config)
        system = mixioc.fit_dynamics(enc.encoded(own, pairs), seed=seed).as_system(
            task.control_cost, task.tau, task.control_bounds, dt=task.dt)
        model = mixioc.fit(system, enc.encoded(own, pairs), method=method, seed=seed,
                           **dict(hyper.get(method, ())))
        policy = enc.EncodedPolicy(stack([own]), model.policy_fn())
        returns = task.evaluate(expert, [policy], 50, split="validation")[0]
        scores[method] = (returns.mean() - references["random"]["mean"]) / (
            references["expert"]["mean"] - references["random"]["mean"])

    state_dynamics = mixioc.fit_dynamics(state_demos, seed=seed, periods=task_periods())
    state_g = np.asarray(jax.vmap(state_dynamics.control_matrix)(states))
    simulator_g = np.asarray(pendulum.step_control_matrix(states))
    return dict(linear=enc.probe_r2(z, targets), quadratic=quadratic_probe(z, targets),
                g_error=relative_g_error(learned_g, true_g), one_step=one_step,
                state_g_error=relative_g_error(state_g, simulator_g), seconds=seconds,
                **scores)


def task_periods():
    return pendulum.PENDULUM_LEARNED.periods


def pixel_configs() -> dict:
    """Image encoders by name, each a change of the one `pendulum-pixels` had before the
    moments (pooling 8, prediction 0.3)."""
    before = dataclasses.replace(obs.default_encoder("pixels"), pool=8, moments=False)
    moments = dataclasses.replace(before, pool=32, moments=True)  # the mean intensity, moments
    return {
        "pool 8": before,
        "pool 8 + moments": dataclasses.replace(before, moments=True),
        "moments": moments,
        "moments, 2 per frame": dataclasses.replace(moments, frame_latent=2),
        "moments, prediction 1": dataclasses.replace(moments, prediction_weight=1.0),
        "moments, prediction 0": dataclasses.replace(moments, prediction_weight=0.0),
    }


def keypoint_configs() -> dict:
    """Learned keypoints (`EncoderConfig.keypoints`) beside the moments, for either scene:
    8 points read by phi, the decoder rebuilding 8 x 8 thumbnails; the same without the
    prediction term, and with the prediction scored on the frames (names without commas, for
    `--configs`)."""
    points = dataclasses.replace(obs.default_encoder("pixels"), pool=4, moments=False,
                                 keypoints=8)
    return {"keypoints": points,
            "keypoints without prediction": dataclasses.replace(points, prediction_weight=0.0),
            "keypoints predicting frames": dataclasses.replace(points, predict_frames=True)}


COLUMNS = ("| encoder | linear probe cos / sin / speed | with products: cos / sin / speed | "
           "latent G error | latent one-step error | state G error (same pairs) | IOCfDMQ 90/10 "
           "| IOCfOD | seconds |\n|---|---|---|---|---|---|---|---|---|")


def row(label, m) -> str:
    fmt = lambda r: " / ".join(f"{v:.2f}" for v in r)  # noqa: E731
    return (f"| {label} | {fmt(m['linear'])} | {fmt(m['quadratic'])} | {m['g_error']:.2f} | "
            f"{m['one_step']:.2f} | {m['state_g_error']:.3f} | {m['iocfdmq']:.2f} | "
            f"{m['iocfod']:.2f} | {m['seconds']:.0f} |")


def compare_configs(names, n_pairs, seeds, expert, scene="pixels") -> None:
    configs = {**pixel_configs(), **keypoint_configs()}
    unknown = sorted(set(names) - set(configs))
    if unknown:
        raise SystemExit(f"unknown --configs {unknown}; choose from {sorted(configs)} or all")
    task = obs.ObservedPendulumTask(sensor=scene)
    print(f"image encoders on {task.name} at N = {', '.join(map(str, n_pairs))} and seeds "
          f"{', '.join(map(str, seeds))}, 90/10 mix; probes at the held-out expert and flipped "
          "states, G and one-step errors at the held-out expert states, scores on 50 "
          "validation episodes\n")
    print(COLUMNS)
    measured = {name: [] for name in names}
    for n in n_pairs:
        for seed in seeds:
            for name in names:
                m = measure(task, expert, n, configs[name], seed=seed)
                measured[name].append(m)
                print(row(f"{name}, N = {n}, seed {seed}", m), flush=True)
    print("\nmeans over the draws\n")
    print(COLUMNS)
    for name, ms in measured.items():
        print(row(name, {key: np.mean([m[key] for m in ms], axis=0) for key in ms[0]}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-pairs", default="400", help="N (with --configs, a list)")
    parser.add_argument("--seed", type=int, default=1000,
                        help="demonstration seed (default: the search's, disjoint from tests)")
    parser.add_argument("--pools", default="2,4,8", help="image poolings to compare")
    parser.add_argument("--sensors", default="range,pixels", help="which sensors to measure")
    parser.add_argument("--configs", help="named image encoders to compare (or all)")
    parser.add_argument("--seeds", default="1000,1001", help="with --configs: seeds")
    parser.add_argument("--scene", default="pixels", choices=obs.IMAGES,
                        help="with --configs: the plain images or those with clutter")
    args = parser.parse_args()
    expert = pendulum.solve_expert()
    if args.configs:
        names = list(pixel_configs()) if args.configs == "all" else args.configs.split(",")
        compare_configs(names, [int(n) for n in args.n_pairs.split(",")],
                        [int(s) for s in args.seeds.split(",")], expert, args.scene)
        return
    args.n_pairs = int(args.n_pairs)
    rows = []
    for weight in (obs.default_encoder("range").prediction_weight, 0.0):
        if "range" in args.sensors.split(","):
            rows.append((f"range, prediction {weight:g}", obs.PENDULUM_RANGE,
                         dataclasses.replace(obs.default_encoder("range"),
                                             prediction_weight=weight)))
        pools = args.pools.split(",") if "pixels" in args.sensors.split(",") else []
        for pool in (int(p) for p in pools):
            config = dataclasses.replace(obs.default_encoder("pixels"), pool=pool, moments=False,
                                         prediction_weight=weight)
            rows.append((f"pixels, pool {pool}, prediction {weight:g}", obs.PENDULUM_PIXELS,
                         config))
    print(f"seed {args.seed}, N = {args.n_pairs}, 90/10 mix; probes at the held-out expert and "
          "flipped states, G and one-step errors at the held-out expert states, scores on 50 "
          "validation episodes\n")
    print(COLUMNS)
    for label, task, config in rows:
        m = measure(task, expert, args.n_pairs, config, seed=args.seed)
        print(row(label, m), flush=True)


if __name__ == "__main__":
    main()
