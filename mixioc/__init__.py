"""mixioc: inverse optimal control from demonstrations of mixed quality (IOCfDMQ).

Everything a user needs is re-exported here; the implementation lives in `mixioc.core`
(the library) and `mixioc.tasks` / `mixioc.experiments` (the paper's tasks and reproductions),
which build on it.
"""

from mixioc.core.builtin import SYSTEMS, pendulum_system
from mixioc.core.config import HYPER_PARAMETERS, FitConfig
from mixioc.core.data import Demonstrations
from mixioc.core.dynamics import DynamicsConfig, DynamicsModel, LearnedSystem, fit_dynamics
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
from mixioc.core.system import AbstractSystem, ControlAffineSystem, linear_system
from mixioc.core.value import AbstractValueModel, KernelValue, MLPPolicy, MLPValue

__all__ = [
    "HYPER_PARAMETERS",
    "METHODS",
    "SYSTEMS",
    "AbstractSystem",
    "AbstractValueModel",
    "ControlAffineSystem",
    "Demonstrations",
    "DynamicsConfig",
    "DynamicsModel",
    "FitConfig",
    "FittedModel",
    "KernelValue",
    "LearnedSystem",
    "MLPPolicy",
    "MLPValue",
    "Method",
    "MixiocError",
    "Trainer",
    "discounted_lqr",
    "fit",
    "fit_dynamics",
    "fit_many",
    "from_minari",
    "get_method",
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
    "reward",
    "suboptimal_distance",
    "to_minari",
    "value_regulariser",
]
