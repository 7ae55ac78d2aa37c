"""mixioc: inverse optimal control from demonstrations of mixed quality (IOCfDMQ).

Everything a user needs is re-exported here; the implementation lives in `mixioc.core`
(the library), `mixioc.tasks` (what experiments run on) and `mixioc.experiments` (the sweep
and search engine, imported when first used), which build on it in that order.
"""

from mixioc.core.builtin import SYSTEMS, pendulum_system
from mixioc.core.config import HYPER_PARAMETERS, FitConfig
from mixioc.core.data import Demonstrations
from mixioc.core.dynamics import DynamicsConfig, DynamicsModel, LearnedSystem, fit_dynamics
from mixioc.core.encoder import EncodedPolicy, Encoder, EncoderConfig, fit_encoder
from mixioc.core.errors import MixiocError
from mixioc.core.fit import fit, fit_many, make_train, policy_error
from mixioc.core.losses import (
    iocfdmq_loss,
    negative_loss,
    optimal_residual,
    positive_loss,
    suboptimal_distance,
    value_regulariser,
)
from mixioc.core.lqr import discounted_lqr
from mixioc.core.methods import METHODS, Method, Trainer, get_method
from mixioc.core.minari_io import from_minari, to_minari
from mixioc.core.model import FittedModel, load
from mixioc.core.policy import policy, raw_policy, reward
from mixioc.core.system import (
    AbstractSystem,
    ControlAffineSystem,
    NominalSystem,
    linear_system,
)
from mixioc.core.value import AbstractValueModel, KernelValue, MLPPolicy, MLPValue
from mixioc.tasks import (
    TASKS,
    GymTask,
    ObservedPendulumTask,
    PendulumTask,
    Task,
    get_task,
    record_episodes,
)

_EXPERIMENTS = {"SearchConfig": "config", "SweepConfig": "config",
                "default_config": "protocols", "run_search": "search", "run_sweep": "sweep"}
"""The engine's entry points and their modules in `mixioc.experiments`, imported on first use
(scipy and matplotlib come with them)."""


def __getattr__(name: str):
    if name in _EXPERIMENTS:
        import importlib

        return getattr(importlib.import_module(f"mixioc.experiments.{_EXPERIMENTS[name]}"), name)
    raise AttributeError(f"module 'mixioc' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)


__all__ = [
    "HYPER_PARAMETERS",
    "METHODS",
    "SYSTEMS",
    "TASKS",
    "AbstractSystem",
    "AbstractValueModel",
    "ControlAffineSystem",
    "Demonstrations",
    "DynamicsConfig",
    "DynamicsModel",
    "EncodedPolicy",
    "Encoder",
    "EncoderConfig",
    "FitConfig",
    "FittedModel",
    "GymTask",
    "KernelValue",
    "LearnedSystem",
    "MLPPolicy",
    "MLPValue",
    "Method",
    "MixiocError",
    "NominalSystem",
    "ObservedPendulumTask",
    "PendulumTask",
    "SearchConfig",
    "SweepConfig",
    "Task",
    "Trainer",
    "default_config",
    "discounted_lqr",
    "fit",
    "fit_dynamics",
    "fit_encoder",
    "fit_many",
    "from_minari",
    "get_method",
    "get_task",
    "iocfdmq_loss",
    "linear_system",
    "load",
    "make_train",
    "negative_loss",
    "optimal_residual",
    "pendulum_system",
    "policy",
    "policy_error",
    "positive_loss",
    "raw_policy",
    "record_episodes",
    "reward",
    "run_search",
    "run_sweep",
    "suboptimal_distance",
    "to_minari",
    "value_regulariser",
]
