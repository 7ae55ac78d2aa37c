"""What a sweep and a search are, as data: `Cell`, `SweepConfig`, `SearchConfig`.

A sweep's cells (method, mix, N, seed) are pure functions of a frozen `SweepConfig`, and its
digest (every setting and the task's expert) is what a sweep folder records and checks
before it resumes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import NamedTuple

from mixioc.core.config import FitConfig
from mixioc.core.dynamics import DynamicsConfig
from mixioc.core.errors import MixiocError
from mixioc.core.methods import get_method
from mixioc.tasks.base import Task

LATER_FIT_FIELDS = {"joint_dynamics": False, "dynamics_weight": 0.1,
                    "stratified_batches": False, "dwbc_alpha": 7.5, "dwbc_eta": 0.5,
                    "iswbc_penalty": 1.0}
"""FitConfig fields added after sweeps were recorded, with the values those sweeps ran with:
a digest leaves a field out while it has that value, so the folders of those sweeps still
resume."""


class Cell(NamedTuple):
    """One fit of a sweep."""

    method: str
    fraction: float
    n_pairs: int
    seed: int


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """One sweep of a task: every (method, mix, N, seed) fit and evaluated."""

    task: Task
    """What to run on (a `mixioc.tasks.Task`)."""
    n_pairs: tuple[int, ...]
    """Numbers of demonstrated pairs N (optimal plus sub-optimal), for the returns and, for a
    task that learns its dynamics, the dynamics' prediction error."""
    extended_pairs: tuple[int, ...] = ()
    """Further N for the returns only."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Seeds; each draws its own demonstrations and network initialisation."""
    suboptimal_fractions: tuple[float, ...] = (0.05, 0.1, 0.3)
    """Sub-optimal shares for the methods that use sub-optimal pairs; the others see N
    optimal pairs (the 100/0 mix)."""
    methods: tuple[str, ...] = ("iocfdmq", "iocfod", "bc")
    """Keys of `mixioc.METHODS`."""
    episodes: int = 100
    """Test episodes per fit (and for the references)."""
    dynamics_fractions: tuple[float, ...] = ()
    """Sub-optimal shares of the training pairs for the dynamics' prediction error (tasks
    that learn their dynamics only)."""
    fit: FitConfig = FitConfig()
    """Settings shared by every fit."""
    hyper: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = ()
    """Per-method settings (the search's choices), ((method, ((name, value), ...)), ...)."""
    dynamics: DynamicsConfig = DynamicsConfig()
    """The dynamic network's settings, for tasks that learn their dynamics."""
    panels: tuple[tuple[str, tuple[str, ...]], ...] = ()
    """The returns figure's panels, ((title, methods), ...); empty: one panel of all."""
    comparisons: tuple[tuple[str, str], ...] = (("iocfdmq", "iocfod"), ("iocfdmq", "bc"),
                                                ("iocfdmq", "bc-tuned"))
    """(method, baseline) pairs whose paired differences over seeds the summary reports (each
    mix of the method against the baseline on the same draw); pairs with a method the sweep
    does not run are skipped."""
    label: str = ""
    """Words after the task's title in captions and figure titles (an ablation's name, for
    one); they change no result, so the digest leaves them out."""
    shared_draws: bool = False
    """The user mixes (`mixioc.tasks.mixes`): every method that learns from every transition
    (the value network's, `Method.every_transition`) runs at share 0 and at every sub-optimal
    share, on the same draw as IOCfDMQ there, so that IOCfOD at a share sees the same optimal
    pairs and, through its dynamics, the same sub-optimal transitions; the paired
    differences pair a share with the same share. False: the paper's protocol, where those
    methods fit the N optimal pairs of share 0 alone."""
    one_draw: bool = False
    """The field's protocols (`mixioc.tasks.field`): every method runs at every share on the
    same draw, whichever pairs it reads, and the paired differences pair a share with the
    same share."""
    axis: str = "N"
    """What the tables' and figures' N counts, in words (`N`, pairs; `K`, the field's
    labelled expert episodes); it changes no result, so the digest leaves it out."""

    def all_pairs(self) -> tuple[int, ...]:
        """Every N of the returns: `n_pairs` and `extended_pairs`, sorted."""
        return tuple(sorted(set(self.n_pairs) | set(self.extended_pairs)))

    def fractions(self, method: str) -> tuple[float, ...]:
        """The mixes `method` is run at."""
        method = get_method(method)
        if method.uses_suboptimal or self.one_draw:
            return self.suboptimal_fractions
        if self.shared_draws and method.every_transition:
            return (0.0, *self.suboptimal_fractions)
        return (0.0,)

    def cells(self) -> list[Cell]:
        """Every fit, block by block (one N), method-major within a block."""
        return [cell for n in self.all_pairs() for cell in self.block(n)]

    def block(self, n_pairs: int, seeds=None) -> list[Cell]:
        """The cells of one N (with `seeds`, those seeds instead of the sweep's)."""
        return [Cell(m, f, n_pairs, s) for m in self.methods for f in self.fractions(m)
                for s in (self.seeds if seeds is None else seeds)]

    def fit_config(self, method: str) -> FitConfig:
        """The shared settings with `method`'s chosen hyper-parameters."""
        return self.fit.replace(**dict(dict(self.hyper).get(method, ())))

    def digest(self) -> str:
        """A short hash of every setting (and of the task's expert), which a sweep folder
        records and checks before it resumes."""
        settings = dataclasses.asdict(self)
        settings.pop("label")  # words only: a folder resumes under another label
        settings.pop("axis")
        for name in ("shared_draws", "one_draw"):  # added later: older folders still resume
            if not settings[name]:
                settings.pop(name)
        for name, default in LATER_FIT_FIELDS.items():
            if settings["fit"].get(name) == default:
                settings["fit"].pop(name)
        text = json.dumps(settings, sort_keys=True, default=str)
        text += json.dumps([type(self.task).__name__, self.task.fingerprint()])
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def validate(self) -> None:
        """Refuse a sweep no run can finish, before anything is fit."""
        for method in self.methods:
            get_method(method)
            self.fit_config(method).validate()
        if not self.seeds or not self.n_pairs or self.episodes < 1:
            raise MixiocError("a sweep needs seeds, pair counts and episodes")
        for f in self.suboptimal_fractions + self.dynamics_fractions:
            if not 0.0 <= f < 1.0:
                raise MixiocError(f"sub-optimal fractions must lie in [0, 1), got {f}")
        if any(int(n) < 1 for n in self.all_pairs()):
            raise MixiocError(f"pair counts must be positive, got {self.all_pairs()}")
        self.dynamics.validate()


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """A brute-force search of every method's grid (`Method.search_grid`), scored on
    validation episodes only, with demonstration seeds the sweep never uses."""

    n_pairs: tuple[int, ...] = (50, 200, 800)
    """N the score averages over."""
    seeds: tuple[int, ...] = (1000, 1001)
    """Demonstration and initialisation seeds: disjoint from the sweep's."""
    episodes: int = 50
    """Validation episodes per fit."""
    fractions: tuple[float, ...] | None = None
    """The mixes a mixed method is scored at; None: the sweep's."""


def share_key(fraction) -> float:
    """A sub-optimal share as the tables write it (two decimals), so cells and rows agree."""
    return float(f"{float(fraction):.2f}")
