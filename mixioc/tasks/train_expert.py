"""Train an expert for a gymnasium task with sbx CrossQ and ship its actor (optional extra
`experts`).

    mixioc train-expert hopper [--steps 130000] [--work runs/experts/hopper]

CrossQ (sbx) with a 256 x 256 critic (the default 1024-wide one runs at 8-10 env steps/s on two
cores; this one at about 100) and XLA held to one thread per op. Every `eval_every` steps the
actor is exported and scored by this package's own batched evaluation on validation episodes
(seeds from `VALIDATION_SEED`, never the test seeds); the best one so far is written atomically
to the expert file, since evaluations swing hard between checkpoints. The model and its replay
buffer are checkpointed at each evaluation, so an interrupted run started again resumes there.
"""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path

import numpy as np

from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_path, atomic_write_text
from mixioc.tasks.actors import (
    action_box_arrays,
    actor_arrays,
    actor_from_arrays,
    expert_path,
    load_expert,
    save_expert,
)
from mixioc.tasks.episodes import VALIDATION_SEED, jax_policy, run_episodes
from mixioc.tasks.gym import GymTask
from mixioc.tasks.registry import get_task

SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def _import_sbx():
    try:
        import sbx
        import torch
    except ImportError:
        raise MixiocError("training an expert needs sbx and torch: install torch==2.13.0 "
                          "first (a CPU build), then pip install 'mixioc[experts]'") from None
    torch.set_num_threads(1)
    return sbx


def train_expert(task_name: str, steps: int = 130_000, work_dir=None, out=None, seed: int = 0,
                 eval_every: int = 10_000, eval_episodes: int = 10,
                 critic_width: int = 256, progress: bool = True,
                 stop_at: float | None = None) -> dict:
    """Train, keeping the best actor by validation return; returns a summary dict.

    `stop_at`: end early once an evaluation's validation return reaches it."""
    task = get_task(task_name)
    if not isinstance(task, GymTask):
        raise MixiocError(f"train-expert trains experts for gymnasium tasks; {task.name} is not "
                          "one")
    sbx = _import_sbx()
    from stable_baselines3.common.callbacks import BaseCallback

    work = Path(work_dir or Path("runs") / "experts" / task.name)
    work.mkdir(parents=True, exist_ok=True)
    out = Path(out) if out is not None else expert_path(task.name)
    checkpoint, buffer = work / "model.zip", work / "replay_buffer.pkl"
    log_path, state_path = work / "evaluations.csv", work / "state.json"
    state = json.loads(state_path.read_text()) if state_path.is_file() else {
        "best_return": -np.inf, "best_step": 0, "seconds": 0.0}
    if out.is_file():
        # Never replace an expert file with a worse actor, whatever the work folder says.
        try:
            _, header = load_expert(out)
            if header.get("task") == task.name:
                state["best_return"] = max(state["best_return"], header["validation_return"])
        except (MixiocError, KeyError):
            pass

    env = task.make_env()
    if checkpoint.is_file() and buffer.is_file():
        model = sbx.CrossQ.load(checkpoint, env=env)
        model.load_replay_buffer(buffer)
        print(f"resuming {task.name} at step {model.num_timesteps}")
        if log_path.is_file():  # rows logged after the checkpoint are redone
            lines = log_path.read_text().splitlines()
            kept = [lines[0]] + [row for row in lines[1:]
                                 if int(row.split(",")[0]) <= model.num_timesteps]
            atomic_write_text(log_path, "\n".join(kept) + "\n")
    else:
        model = sbx.CrossQ("MlpPolicy", env, seed=seed, verbose=0, buffer_size=steps,
                           policy_kwargs=dict(net_arch=dict(pi=[256, 256],
                                                            qf=[critic_width, critic_width])))
    started = time.perf_counter() - state["seconds"]

    def export() -> dict[str, np.ndarray]:
        actor = model.policy.actor_state
        arrays = actor_arrays(actor.params, actor.batch_stats)
        arrays.update(action_box_arrays(env.action_space.low, env.action_space.high))
        # The JAX actor must act as sbx's own deterministic policy does; a few of sbx's own
        # actions travel in the file, so the tests can check it without sbx.
        states = model.replay_buffer.observations[:256, 0]
        ours = np.asarray(actor_from_arrays(arrays)(states))
        theirs, _ = model.predict(states, deterministic=True)
        if not np.allclose(ours, theirs, atol=1e-4):
            raise MixiocError(f"exported actor disagrees with sbx by "
                              f"{np.abs(ours - theirs).max():.2e}")
        arrays["probe_states"] = np.asarray(states[::32], np.float32)
        arrays["probe_actions"] = np.asarray(theirs[::32], np.float32)
        return arrays

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % eval_every:
                return True
            arrays = export()
            returns = run_episodes(task.env_id, jax_policy(actor_from_arrays(arrays)),
                                   range(VALIDATION_SEED, VALIDATION_SEED + eval_episodes)).returns
            mean = float(returns.mean())
            seconds = time.perf_counter() - started
            better = mean > state["best_return"]
            if better:
                state.update(best_return=mean, best_step=self.num_timesteps)
                save_expert(out, arrays, dict(
                    task=task.name, env_id=task.env_id, algorithm="sbx CrossQ",
                    sbx_version=sbx.__version__, seed=seed, steps=self.num_timesteps,
                    actor=[256, 256], critic=[critic_width, critic_width],
                    validation_return=mean, validation_std=float(returns.std()),
                    validation_episodes=eval_episodes))
            new = not log_path.is_file()
            with open(log_path, "a", newline="") as stream:
                writer = csv.writer(stream)
                if new:
                    writer.writerow(["step", "validation_return", "validation_std", "seconds",
                                     "best"])
                writer.writerow([self.num_timesteps, f"{mean:.1f}", f"{returns.std():.1f}",
                                 f"{seconds:.0f}", int(better)])
            if progress:
                print(f"{task.name} step {self.num_timesteps}: validation {mean:.0f} "
                      f"(best {state['best_return']:.0f} at {state['best_step']}), "
                      f"{self.num_timesteps / max(seconds, 1e-9):.0f} steps/s", flush=True)
            # The buffer first, then the model: a checkpoint is complete once its model is.
            with atomic_path(buffer) as temporary:
                model.save_replay_buffer(temporary)
            with atomic_path(checkpoint) as temporary:
                model.save(temporary.with_suffix(".zip"))
                os.replace(temporary.with_suffix(".zip"), temporary)
            state["seconds"] = seconds
            state["step"] = self.num_timesteps
            atomic_write_text(state_path, json.dumps(state))
            return stop_at is None or mean < stop_at

    remaining = steps - model.num_timesteps
    if stop_at is not None and state["best_return"] >= stop_at:
        remaining = 0
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=Evaluate(), reset_num_timesteps=False,
                    progress_bar=False)
    env.close()
    if not out.is_file():
        raise MixiocError(f"training ended before the first evaluation (every {eval_every} "
                          "steps); no expert was written")
    return dict(task=task.name, expert=str(out), **state)


def main(argv=None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--steps", type=int, default=130_000)
    parser.add_argument("--work")
    parser.add_argument("--out")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--stop-at", type=float, help="end once validation reaches this return")
    args = parser.parse_args(argv)
    print(json.dumps(train_expert(args.task, args.steps, args.work, args.out, args.seed,
                                  args.eval_every, stop_at=args.stop_at)))


if __name__ == "__main__":
    os.environ.setdefault("XLA_FLAGS", SINGLE_THREAD_XLA)
    main()
