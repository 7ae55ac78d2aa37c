"""What a method is: how it sees the demonstrations, and the trainer that fits it.

A `Trainer` holds the training functions of a family of methods (the value network of eq. 14,
the SE-kernel least squares, behaviour cloning). A `Method` is a trainer plus how it reads the
data: which pairs it trains on, whether it reads their labels, how it is searched, and how it
is named in tables and figures. Methods of one trainer stack into one compiled program.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The training functions of one family of methods.

    Either iterative (`initial` and `loss`, trained by the compiled Adam loop of
    `mixioc.core.fit`) or in closed form (`solve`).
    """

    name: str
    """Short name of the family ('value', 'kernel', 'bc'), for progress bars."""
    produces: str
    """'value': a value model V whose policy is eq. 5 (so the fit reads G); 'policy': a policy
    network that maps states to controls directly (G is never read)."""
    initial: Callable | None = None
    """(key, input_map, output_scale, system, config) -> the untrained model."""
    loss: Callable | None = None
    """(model, system, batch, settings) -> (scalar loss, dict of its parts): pure; `settings`
    is the fit's `FitConfig` with its traced hyper-parameters (`FitConfig.traced`)."""
    solve: Callable | None = None
    """(system, pairs, key, config, input_map, control_scale) -> the fitted model."""
    weight_decay: bool = False
    """Train with decoupled weight decay (AdamW, `FitConfig.weight_decay`)."""
    early_stopping: bool = False
    """Its loss reports a 'validation' part (on held-out pairs): the fit returns the
    parameters of the chunk where that was lowest."""
    paired_batches: str | None = None
    """With `FitConfig.batch_size`, each step draws batch_size D+ pairs and as many among the
    others ('other') or among all pairs ('union'), each half with the other half's weight
    zeroed (`mixioc.core.fit.stratified_rows`); None: as `FitConfig.stratified_batches` says
    for a value network, uniformly over all pairs for the rest."""
    criterion: str | None = None
    """A non-negative part of the loss that the stopping test reads instead of the total (a
    total that may be negative: a likelihood with learned variance)."""
    union_normaliser: bool = False
    """Normalise the network's input by every pair the fit is given, D- included, whatever
    `FitConfig.suboptimal_in_normaliser` says (a discriminator reads both sets)."""

    def __post_init__(self):
        if self.produces not in ("value", "policy"):
            raise ValueError(f"a trainer produces 'value' or 'policy', not {self.produces!r}")
        if (self.solve is None) == (self.initial is None or self.loss is None):
            raise ValueError("a trainer has either initial and loss, or solve")
        if self.paired_batches not in (None, "other", "union"):
            raise ValueError(f"paired_batches is None, 'other' or 'union', not "
                             f"{self.paired_batches!r}")

    @property
    def iterative(self) -> bool:
        """Whether the compiled gradient loop trains it (and so it can be vmapped)."""
        return self.solve is None

    @property
    def reads_dynamics(self) -> bool:
        """Whether the fit needs G(x) (a value model's policy is R^-1 G^T grad V)."""
        return self.produces == "value"


@dataclasses.dataclass(frozen=True)
class Method:
    """One entry of `mixioc.METHODS`."""

    name: str
    """Its key in the registry, as the CLI and the tables spell it."""
    label: str
    """How tables and figures name it (a mixed method adds its mix, e.g. 'IOCfDMQ 95/5')."""
    summary: str
    """One line: what it fits, on which pairs."""
    trainer: Trainer
    uses_suboptimal: bool
    """Whether D- pairs are in its training set at all (else it sees D+ only)."""
    labels: bool
    """Whether it reads the quality labels (False: every pair it sees counts as optimal)."""
    search_grid: tuple[tuple[tuple[str, float], ...], ...] = ()
    """The brute-force grid of its hyper-parameters, one tuple of (FitConfig field, value)
    per point."""
    search_base: str | None = None
    """A method whose searched choice this one starts from (its grid varies only its own
    settings on top), or None."""
    plot_style: str | tuple = "-"
    """matplotlib line style in the figures."""

    def display(self, fraction: float) -> str:
        """Its label in a table: a mixed method's carries its optimal/sub-optimal shares, and
        so does IOCfOD's on a draw with sub-optimal pairs (the user mixes' shared draws, where
        its dynamics read them)."""
        if self.uses_suboptimal or fraction > 0:
            return f"{self.label} {100 - 100 * fraction:.0f}/{100 * fraction:.0f}"
        return self.label

    def grid(self) -> list[dict]:
        """The search grid as a list of {field: value} settings."""
        return [dict(point) for point in self.search_grid]

    @property
    def every_transition(self) -> bool:
        """Whether its fit is given every pair, whatever it makes of the labels: a value
        network trained by gradient, whose dynamics (learned, or refined in a joint fit) learn
        from every transition, good or bad. Its losses read only the pairs its `weights` pick,
        so D- reaches IOCfOD's value network through nothing but the dynamics."""
        return self.trainer.reads_dynamics and self.trainer.iterative

    def training_pairs(self, demos: Demonstrations) -> Demonstrations:
        """The pairs its fit is given: all of them for a method that uses D- or learns from
        every transition (`every_transition`), else the optimal ones only."""
        if not (self.uses_suboptimal or self.every_transition):
            return demos.optimal_only()
        if demos.n_optimal == 0:
            raise MixiocError("demonstrations have no optimal pairs")
        return demos

    def weights(self, demos: Demonstrations) -> tuple[np.ndarray, np.ndarray]:
        """Per pair of `training_pairs(demos)`, its weight in D+ and in D- (each 0 or 1): an
        unlabelled pair is in neither (`Demonstrations.unlabelled`)."""
        optimal = (demos.optimal.astype(np.float32) if self.labels
                   else np.ones(demos.n, np.float32))
        suboptimal = (demos.labelled_suboptimal.astype(np.float32)
                      if self.uses_suboptimal and self.labels
                      else 1.0 - optimal if self.uses_suboptimal
                      else np.zeros(demos.n, np.float32))
        return optimal, suboptimal


def product_grid(**axes) -> tuple[tuple[tuple[str, float], ...], ...]:
    """Every combination of the given values, the first axis varying slowest:
    product_grid(a=(1, 2), b=(3,)) -> (((a, 1), (b, 3)), ((a, 2), (b, 3)))."""
    points = [()]
    for name, values in axes.items():
        points = [point + ((name, float(value)),) for point in points for value in values]
    return tuple(points)
