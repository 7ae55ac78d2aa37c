"""The `Task` interface: what an experiment needs of a task (the registry is
`mixioc.tasks.registry`).

A task is a configured, frozen description (a dataclass, so that a sweep's settings, task
included, can be written down and compared); what it computes once per run (an expert, pools
of demonstrations) is returned by `prepare` and handed back to its other methods. The
experiment engine (`mixioc.experiments`) is written against this interface only.
"""

from __future__ import annotations

import abc
import dataclasses
import re
from pathlib import Path
from typing import Any

import numpy as np

from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.system import AbstractSystem, NominalSystem

SPLITS = ("test", "validation")
"""Episodes are drawn for one of two purposes, from start states no other purpose uses:
'test' (the reported returns) and 'validation' (the hyper-parameter search)."""


class Task(abc.ABC):
    """What a sweep needs of a task. Concrete tasks are frozen dataclasses."""

    @property
    @abc.abstractmethod
    def name(self) -> str:
        """Its key in `TASKS` (or its gymnasium id), the name of its runs and records."""

    @property
    @abc.abstractmethod
    def title(self) -> str:
        """One line for table captions and figure titles."""

    @property
    @abc.abstractmethod
    def state_dim(self) -> int: ...

    @property
    @abc.abstractmethod
    def control_dim(self) -> int: ...

    @property
    @abc.abstractmethod
    def control_cost(self) -> np.ndarray:
        """R, (d_u, d_u)."""

    @property
    @abc.abstractmethod
    def control_bounds(self) -> tuple[np.ndarray, np.ndarray] | None: ...

    @property
    @abc.abstractmethod
    def tau(self) -> float:
        """The discount time constant (it enters a recovered reward, not a fit's policy)."""

    @property
    @abc.abstractmethod
    def dt(self) -> float:
        """Seconds per step."""

    @property
    @abc.abstractmethod
    def episode_steps(self) -> int:
        """The most steps of an episode."""

    metrics: tuple[str, ...] = ()
    """Extra per-fit result columns the task measures (e.g. 'policy_error')."""

    dynamics_metrics: tuple[str, ...] = ()
    """Extra columns of the dynamics table (e.g. 'g_error', where `true_control_matrix` can
    say what G should be)."""

    periods: tuple[float, ...] = ()
    """Per state dimension its period (0 for none; empty: none is periodic), for a dynamic
    network learned on the task's states (an angle enters it as (cos, sin))."""

    def draws(self) -> dict:
        """What a sweep's demonstrations and test episodes depend on. Two sweeps whose tasks
        give the same draws pair seed by seed (`mixioc compare`), even if the tasks differ in
        something else (a known model against a learned one); by default the task's fields."""
        return dataclasses.asdict(self) if dataclasses.is_dataclass(self) else {"name": self.name}

    def system(self) -> AbstractSystem | None:
        """The known control-affine model, or None: then it is learned from the data."""
        return None

    def nominal_system(self) -> AbstractSystem:
        """The system a method that never reads G (behaviour cloning) is fit with: the known
        one, or R, tau and the bounds with F = 0 and G = 0."""
        known = self.system()
        if known is not None:
            return known
        return NominalSystem(self.state_dim, self.control_cost, self.tau, self.control_bounds,
                             name=self.name, periods=self.periods)

    @abc.abstractmethod
    def prepare(self, work: Path | None, progress: bool = False, seeds=()) -> Any:
        """Make what the task's other methods need (an expert, pools of demonstrations for
        the demonstration seeds `seeds`), keeping files in the folder `work` where it has
        any; returns it."""

    def reference_data(self):
        """What `references` and `evaluate` need, without what only a sweep needs (pools of
        demonstrations): by default all of `prepare`."""
        return self.prepare(None)

    @abc.abstractmethod
    def demonstrations(self, data, fraction: float, n_pairs: int, seed: int
                       ) -> Demonstrations:
        """N pairs, round(N * fraction) of them sub-optimal (how they are made is the task's:
        the pendulum flips the expert's control, a gymnasium task takes the last pairs of
        random episodes that fell), with next states; the same (fraction, N, seed) always gives
        the same set. Draws are paired (common random numbers): at one (N, seed) the share f
        keeps the first N - round(N f) of the N optimal pairs that f = 0 gives and adds
        sub-optimal pairs that hold those of every smaller share; different seeds draw from
        episodes of their own."""

    @abc.abstractmethod
    def references(self, data, episodes: int, split: str = "test", seed: int | None = None
                   ) -> dict:
        """{'expert': {'mean', 'std'}, 'random': {...}, ...} returns on the split's episodes,
        the ones `evaluate` runs (`seed`, if given, replaces the split's first seed)."""

    @abc.abstractmethod
    def evaluate(self, data, policies: list, episodes: int, split: str = "test",
                 seed: int | None = None) -> np.ndarray:
        """The task's batched rollout: returns of every policy of `policies` (each a
        `StackedPolicy`, or any JAX policy (n, d_x) -> (n, d_u), which counts as one), shape
        (policies' fits, episodes), each on the same `episodes` episodes of the split (or from
        `seed`), all stepped side by side."""

    def true_control_matrix(self, data, states, controls) -> np.ndarray | None:
        """The simulator's own one-step control matrix d x_{t+1} / d u_t at (x_t, u_t), shape
        (n, d_x, d_u), what a learned G_nu tries to be; None if the task cannot say."""
        return None

    def held_out(self, data) -> tuple[Demonstrations, Demonstrations] | None:
        """(optimal, sub-optimal) pairs no fit trains on, for the policy error and the
        dynamics' prediction error; None if the task has none."""
        return None

    encoder_config = None
    """For a task whose states are observations (images, range readings), the
    `mixioc.core.encoder.EncoderConfig` of the encoder every fit learns first, from its own
    training pairs; None for a task whose states are states."""

    def probe_targets(self, data) -> tuple[np.ndarray, np.ndarray] | None:
        """Observations no fit trains on and what each shows of the true state (n, k), for a
        linear probe of each encoder's latent: target j is the j-th of the task's `metrics`
        that start with 'probe_'. None if the task has none."""
        return None

    def check_pairs(self, data, needs) -> None:  # noqa: B027 - a hook most tasks keep empty
        """Refuse, before any fit, (N, fraction) requests the task cannot supply (by default
        it can supply any)."""

    def fingerprint(self) -> str:
        """Whatever outside the task's fields changes its results (an expert file's digest),
        so that a sweep folder refuses results made with another."""
        return ""

    @property
    def slug(self) -> str:
        """The name as a file name: anything but letters, digits, '.', '_' and '-' becomes
        '-' (a gymnasium id such as 'mixioc-test/Balance-v0' holds a '/')."""
        return re.sub(r"[^A-Za-z0-9._-]+", "-", self.name)

    @abc.abstractmethod
    def first_seed(self, split: str = "test") -> int:
        """The seed a split's episodes start from (a reset seed, or a start-state key)."""

    @abc.abstractmethod
    def expert_policy(self, data):
        """The expert of `data` (from `prepare`) as a JAX policy, states (n, d_x) -> controls
        (n, d_u)."""

    def has_expert(self) -> bool:
        """Whether the task can make the paper's demonstrations and references."""
        return True

    def check_split(self, split: str) -> None:
        if split not in SPLITS:
            raise MixiocError(f"split must be one of {SPLITS}, got {split!r}")
