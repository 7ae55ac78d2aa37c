"""Settings of a fit: one frozen dataclass, each field documented, validated in one place."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.errors import MixiocError
from mixioc.core.value import ACTIVATIONS

PAIRED_BATCH = 256
"""The mini-batch of a trainer that draws paired batches (`Trainer.paired_batches`: DWBC,
ISW-BC), per set, where `batch_size` is None: the official codes' size."""

DWBC_SPREAD = 0.1 * 0.9
"""The least d (1 - d) of DWBC's discriminator output d, clipped to [0.1, 0.9]: an expert
pair's weight alpha - 1 - eta / (d (1 - d)) stays positive for every d where alpha exceeds
1 + eta / 0.09 (`mixioc.core.methods.weighted.dwbc_policy_weights`)."""

HYPER_PARAMETERS = ("learning_rate", "lambda_minus", "margin", "lambda_value", "output_gain",
                    "weight_decay", "keep_best", "dynamics_weight", "dwbc_alpha", "dwbc_eta",
                    "iswbc_penalty")
"""The fields of FitConfig that a compiled fit takes as traced inputs (and so can vmap over)."""


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Everything a fit needs besides the system, the data and the seed."""

    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the value (or BC) network; the paper's is (64, 64)."""
    activations: tuple[str, ...] = ("tanh", "cosh")
    """One activation per hidden layer; the paper's value network uses tanh then cosh."""
    periodic_features: bool = True
    """Feed periodic state dimensions (system.periods) as (cos, sin); the paper feeds raw x."""
    saturated: bool = True
    """With bounds, match the clipped policy (see losses.py); False is the paper's raw form."""
    squashed: bool | None = None
    """With bounds, the value network's policy is m + b tanh((phi - m) / b) (the box's centre m,
    half width b), the closed form of a barrier control cost, fit by its matching loss (see
    losses.py); False (the paper's) clips phi. None (the default) chooses by the system
    (`resolved`): True for the value network on a learned system with bounds, where it
    measured best (RESULTS, issue 30), else False. The model keeps the choice made: its
    policy and reward use the same form."""
    learning_rate: float = 3e-3
    """Adam's peak step size; a cosine schedule decays it to 2% over max_steps."""
    lambda_minus: float = 0.1
    """Weight of the hinge L- (eq. 14). Small by default: a flipped control -u* lies within the
    margin of u* wherever u* is near zero, and there the hinge pulls against the truth (on the
    LQ test 1.0 tripled the gain error); the pendulum searches chose 0.1 too."""
    margin: float = 0.1
    """epsilon, the hinge margin, in units of control_scale^2. 0.1 by default: with whole
    random-policy episodes as D- (issue 30's files, ten draws each) margin 1 put IOCfDMQ
    0.06 behind IOCfOD on Walker2d-v5 ([-0.13, -0.02]), 0.1 level with it on Walker2d and
    Hopper-v5 (+0.01 [+0.00, +0.05] and +0.005 [+0.000, +0.013]): a random control near the
    policy is no evidence against it (RESULTS section 20). The recorded sweeps ran with 1
    where their search chose none."""
    lambda_value: float = 1e-4
    """lambda, the weight of B = mean (V / output_scale)^2 (eq. 14)."""
    suboptimal_in_regulariser: bool = False
    """B over every pair the fit is given, D- included (the paper's "entire training
    demonstrations"), for IOCfOD given D- too; False (the default) over D+ only, so that the
    sub-optimal pairs reach the value network through L- alone (lambda_minus = 0 then makes
    IOCfDMQ IOCfOD: tests/test_mixed.py). The recorded sweeps ran with True."""
    suboptimal_in_normaliser: bool = False
    """The input normalisation and scales from every pair the fit is given, D- included;
    False (the default) from D+ only. Random states far from the expert's shrink the
    expert's into a corner of the input (on the LQ test, D- 100 away quadrupled the policy
    error), where they can also widen a narrow D+ (the pendulum's IOCfDMQ lead at small N is
    mostly this: RESULTS section 6). The recorded sweeps ran with True."""
    state_box: tuple[tuple[float, float], ...] | None = None
    """Normalise the network's input by this box, one (low, high) per state dimension (shift
    its centre, divide by (high - low) / sqrt(12), the spread of a uniform on it), instead of
    by the training states' mean and spread; periodic dimensions enter as (cos, sin) either
    way. None (the default): from the data."""
    output_gain: float = 1.0
    """Multiplies the data-derived value scale s (see data_scales): larger lets the raw policy
    reach well past the control bounds, as a bang-bang optimum does."""
    max_steps: int = 2000
    """Most optimiser steps (on the pendulum 4000 did no better than 2000)."""
    batch_size: int | None = None
    """Pairs per optimiser step, drawn uniformly with replacement at each step; None (the
    default) uses every pair at every step. Fits on many thousands of pairs need it."""
    stratified_batches: bool = True
    """With `batch_size`, a value fit's step draws batch_size pairs among D+ and as many
    among the others (D-, and pairs only the dynamics read), so that the sub-optimal pairs
    never take the optimal ones' place (`mixioc.core.fit.stratified_rows`); False draws
    batch_size among all pairs, as before issue 30."""
    check_every: int = 100
    """Steps per compiled chunk; convergence is tested between chunks."""
    tolerance: float = 1e-3
    """A chunk counts as an improvement if it lowers the best mean loss by this fraction."""
    patience: int = 4
    """Stop after this many chunks in a row without improvement."""
    loss_floor: float = 1e-5
    """Stop once the mean loss (in control-scale units) is below this: a fit that good has
    nothing left to gain."""
    kernel_centers: int = 256
    """IOCfOD-kernel: most kernel centres, drawn from the optimal states."""
    kernel_width: float = 0.5
    """IOCfOD-kernel: sigma of eq. 8 in normalised-state units."""
    kernel_ridge: float = 1e-6
    """IOCfOD-kernel: ridge on alpha, relative to the mean diagonal of the normal equations."""
    bc_activations: tuple[str, ...] = ("tanh", "tanh")
    """Behaviour cloning's hidden activations."""
    weight_decay: float = 1e-4
    """Decoupled weight decay (AdamW) of the trainers that use it (tuned behaviour cloning's);
    the others ignore it."""
    keep_best: float = 1.0
    """Trainers that hold out pairs (tuned behaviour cloning): 1 returns the step with the
    lowest held-out loss, 0 the last step. A number, so that a search can vmap over it."""

    joint_dynamics: bool | None = None
    """On a learned system (`LearnedSystem`), fit the value network and refine the dynamic
    network together, by L_IOC + dynamics_weight (NLL - its floor) (`mixioc.core.joint`);
    False (the paper's) fits V on the dynamic network's G as it was learned. None (the
    default) chooses by the system (`resolved`): True for the value network on a learned
    system, where it measured best (RESULTS, issue 30), else False."""
    dynamics_weight: float = 0.1
    """beta, the weight of the dynamics NLL in a joint fit: large keeps the separately
    learned G, 0 leaves G to the policy loss alone."""
    dwbc_alpha: float = 7.5
    """DWBC: alpha, the weight of its plain cloning term on D+ (the official default)."""
    dwbc_eta: float = 0.5
    """DWBC: eta, the positive-unlabelled prior, the share of expert pairs assumed among the
    other pairs' kind (the official default)."""
    iswbc_penalty: float = 1.0
    """ISW-BC: the weight of its discriminator's gradient penalty (the official default)."""

    def __post_init__(self):
        # A box given as lists (or read back from JSON) becomes tuples, so that configs stay
        # hashable; anything that does not convert is left for validate() to refuse.
        if self.state_box is not None:
            try:
                box = tuple((float(low), float(high)) for low, high in self.state_box)
            except (TypeError, ValueError):
                return
            object.__setattr__(self, "state_box", box)

    def resolved(self, system, method, demos=None) -> FitConfig:
        """The settings a fit of `method` (a `Method`) on `system` runs with: `squashed` and
        `joint_dynamics` left at None are chosen by the system, True for a value network
        trained by gradient on a learned system (squashed only with bounds, the joint fit
        only where `demos`, when given, have the next states it learns from), else False;
        a trainer that draws paired batches (DWBC's, ISW-BC's) gets `batch_size`
        `PAIRED_BATCH` where it is None."""
        learned = bool(getattr(system, "learned", False)) and method.every_transition
        changes = {}
        if self.squashed is None:
            changes["squashed"] = learned and system.bounded
        if self.joint_dynamics is None:
            changes["joint_dynamics"] = learned and (demos is None
                                                     or demos.next_states is not None)
        if self.batch_size is None and method.trainer.paired_batches:
            changes["batch_size"] = PAIRED_BATCH  # DWBC and ISW-BC step on mini-batches
        return self.replace(**changes) if changes else self

    def replace(self, **changes) -> FitConfig:
        """A copy with `changes` to its fields; an unknown field name is refused."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise MixiocError(f"unknown fit setting(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    def hyper(self) -> dict[str, jax.Array]:
        """The traced hyper-parameters (HYPER_PARAMETERS) as float32 scalars."""
        return {name: jnp.float32(getattr(self, name)) for name in HYPER_PARAMETERS}

    def traced(self, hyper: dict) -> FitConfig:
        """This config with its hyper-parameters (HYPER_PARAMETERS) taken from `hyper` (the
        traced scalars of a compiled fit): the one settings object a loss reads, static
        choices (saturated, squashed, ...) and traced weights alike."""
        return dataclasses.replace(self, **{name: hyper[name] for name in HYPER_PARAMETERS})

    def static(self) -> FitConfig:
        """What a compiled fit is specialised on: every traced hyper-parameter zeroed, and
        the state box (which shapes only the input map, built outside the compiled fit)
        dropped. Fits whose configs share this share one compiled program."""
        return self.replace(state_box=None, **{name: 0.0 for name in HYPER_PARAMETERS})

    def validate(self) -> None:
        """Refuse settings no fit can use, with one line naming the field."""
        for field in dataclasses.fields(self):  # "false" or 0 would pass as a truth value
            value = getattr(self, field.name)
            if field.type in (bool, "bool") and not isinstance(value, bool | np.bool_):
                raise MixiocError(f"{field.name} must be True or False, got {value!r}")
            if field.type == "bool | None" and not (value is None
                                                    or isinstance(value, bool | np.bool_)):
                raise MixiocError(f"{field.name} must be True, False or None (chosen by the "
                                  f"system), got {value!r}")
        positive = ["learning_rate", "margin", "kernel_width", "max_steps", "check_every",
                    "patience", "output_gain"]
        for name in positive:
            if not getattr(self, name) > 0:
                raise MixiocError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ["lambda_minus", "lambda_value", "kernel_ridge", "tolerance", "loss_floor",
                     "weight_decay", "dynamics_weight", "iswbc_penalty"]:
            if not getattr(self, name) >= 0:
                raise MixiocError(f"{name} must be non-negative, got {getattr(self, name)}")
        if not np.isfinite(self.dynamics_weight):
            raise MixiocError(f"dynamics_weight must be finite, got {self.dynamics_weight}")
        if not 0 < self.dwbc_eta < 1:
            raise MixiocError(f"dwbc_eta must be in (0, 1), got {self.dwbc_eta}")
        if not np.isfinite(self.dwbc_alpha):
            raise MixiocError(f"dwbc_alpha must be finite, got {self.dwbc_alpha}")
        floor = 1.0 + self.dwbc_eta / DWBC_SPREAD
        if self.dwbc_alpha <= floor:
            raise MixiocError(
                f"dwbc_alpha must exceed 1 + dwbc_eta / 0.09 = {floor:.3g} (got "
                f"{self.dwbc_alpha}): below it an expert pair the discriminator is sure of "
                "gets a negative weight, and DWBC pushes its policy away from the expert")
        if self.keep_best not in (0.0, 1.0):
            raise MixiocError(f"keep_best must be 0 or 1, got {self.keep_best}")
        if not 0 <= self.tolerance < 1:
            raise MixiocError(f"tolerance must be in [0, 1), got {self.tolerance}")
        if self.batch_size is not None and int(self.batch_size) < 1:
            raise MixiocError(f"batch_size must be None or at least 1, got {self.batch_size}")
        if self.state_box is not None:
            try:
                box = np.asarray(self.state_box, dtype=float)
            except (TypeError, ValueError):
                box = np.zeros((0,))
            if box.ndim != 2 or box.shape[1] != 2 or not np.all(np.isfinite(box)) or not np.all(
                    box[:, 1] > box[:, 0]):
                raise MixiocError(f"state_box must be one finite (low, high) with low < high per "
                                  f"state dimension, got {self.state_box}")
        if int(self.kernel_centers) < 1:
            raise MixiocError(f"kernel_centers must be at least 1, got {self.kernel_centers}")
        if not self.hidden or any(int(width) < 1 for width in self.hidden):
            raise MixiocError(f"hidden must be positive layer widths, got {self.hidden}")
        for name in ("activations", "bc_activations"):
            names = getattr(self, name)
            if len(names) != len(self.hidden):
                raise MixiocError(f"hidden {self.hidden} needs one of {name} per layer, "
                                  f"got {names}")
            unknown = [a for a in names if a not in ACTIVATIONS]
            if unknown:
                raise MixiocError(f"unknown activation(s) {unknown} in {name}; choose from "
                                  f"{', '.join(sorted(ACTIVATIONS))}")
