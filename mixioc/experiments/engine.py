"""The experiment engine: one sweep, one search, for every task.

A sweep is data: its cells (method, mix, N, seed) are pure functions of a frozen
`SweepConfig`, its blocks (the cells of one N) are the units the engine batches (one compiled
program per trainer, one batched evaluation for the block), and its results go into a table
that is rewritten atomically after every block, so that an interrupted sweep started again
resumes where it stopped. An executor decides only where blocks run. The task (a `Task`)
supplies the data and the evaluation; the methods (`mixioc.METHODS`) supply the fits.

Tasks without a known model learn their dynamics per training set with the paper's dynamic
network, and also get the dynamics' prediction error on held-out pairs (the paper's Fig. 2a).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from mixioc.core.batched import PolicyChain, fit_stack
from mixioc.core.config import FitConfig
from mixioc.core.data import Demonstrations
from mixioc.core.dynamics import DynamicsConfig, fit_dynamics_many, prediction_error
from mixioc.core.encoder import EncodedPolicy, encode, encoded, fit_encoders, probe_r2
from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_text, default_cache_dir
from mixioc.core.methods import METHODS, get_method
from mixioc.core.trees import stack, take
from mixioc.experiments.executors import Executor, LocalExecutor
from mixioc.experiments.paired import (
    FAILING_SCORE,
    bootstrap_ci,
    failing,
    interval_text,
    paired_differences,
    paired_dynamics,
    paired_table,
)
from mixioc.experiments.records import ResultTable, claim, read_rows
from mixioc.tasks.base import Task, get_task

BASE_COLUMNS = ("method", "suboptimal_fraction", "n_pairs", "seed", "average_return",
                "normalized_score")
DYNAMICS_COLUMNS = ("task", "suboptimal_fraction", "n_pairs", "seed", "error_optimal",
                    "error_suboptimal")
RECORDED = Path(__file__).with_name("hyperparameters.json")
"""The package's recorded search choices (read-only), keyed by task name (and ablation):
what `default_config` uses. `mixioc search` writes to a file the user names."""


LATER_FIT_FIELDS = {"joint_dynamics": False, "dynamics_weight": 0.1,
                    "stratified_batches": False}
"""FitConfig fields added after sweeps were recorded, with the values those sweeps ran with:
a digest leaves a field out while it has that value, so the folders of those sweeps still
resume."""

MEASURED_SETTINGS = (("squashed", False), ("joint_dynamics", False),
                     ("stratified_batches", False), ("suboptimal_in_normaliser", True),
                     ("suboptimal_in_regulariser", True), ("margin", 1.0))
"""The settings every sweep protocol recorded before issue 30 ran with, where the library's
defaults have since changed (to the squashed policy and the joint fit on a learned system,
sub-optimal pairs that reach a value fit through L- alone, and the hinge's margin 0.1): those
protocols keep them (a recorded search's choice still overrides them),
so their tables stand as measured. A protocol whose `settings` is "library" runs on the
library's defaults instead, as `mixioc fit` does (`fit_defaults`)."""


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

    def all_pairs(self) -> tuple[int, ...]:
        """Every N of the returns: `n_pairs` and `extended_pairs`, sorted."""
        return tuple(sorted(set(self.n_pairs) | set(self.extended_pairs)))

    def fractions(self, method: str) -> tuple[float, ...]:
        """The mixes `method` is run at."""
        method = get_method(method)
        if method.uses_suboptimal:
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
        if not settings["shared_draws"]:  # added later: older folders still resume
            settings.pop("shared_draws")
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


# --- configurations --------------------------------------------------------------------------

def chosen_hyper(task_name: str, ablation: str | None = None, path=None) -> tuple:
    """The recorded search choices for a task (and ablation) as `SweepConfig.hyper`: from
    `path` (a file `mixioc search` wrote), else the package's record; empty if none."""
    path = Path(path) if path is not None else RECORDED
    key = task_name + (f"/{ablation}" if ablation else "")
    if not path.is_file():
        if path != RECORDED:
            raise MixiocError(f"hyper-parameter file {path} does not exist")
        return ()
    try:
        chosen = json.loads(path.read_text()).get(key, {}).get("chosen", {})
    except (OSError, json.JSONDecodeError, AttributeError):
        raise MixiocError(f"{path} is not a readable hyper-parameter record") from None
    return tuple((m, tuple(sorted(v.items()))) for m, v in sorted(chosen.items()))


def recorded_hyper(task, ablation: str | None = None, path=None) -> tuple:
    """A task's recorded choices (`chosen_hyper`), method by method: a method's choice from
    the task's own search when one is recorded under its name, else from the task it takes
    its settings from (`Task.hyperparameter_key`)."""
    own = dict(chosen_hyper(task.name, ablation, path))
    if task.hyperparameter_key == task.name:
        return tuple(sorted(own.items()))
    base = dict(chosen_hyper(task.hyperparameter_key, ablation, path))
    return tuple(sorted((base | own).items()))


def check_record(task, path, ablation: str | None = None) -> None:
    """Refuse a hyper-parameter file that holds no choices for `task`: none under its name or
    the one it takes its settings from (`Task.hyperparameter_key`), with or without
    `ablation`. Read as it stands, it would leave every method on FitConfig's defaults."""
    task = get_task(task)
    names = dict.fromkeys((task.name, task.hyperparameter_key))
    variants = dict.fromkeys((None, ablation))
    if any(chosen_hyper(name, variant, path) for name in names for variant in variants):
        return
    keys = [name + (f"/{variant}" if variant else "") for name in names for variant in variants]
    raise MixiocError(f"{path} holds no choices for {task.name} (looked for "
                      f"{', '.join(keys)}); without them every method would run on the "
                      "defaults")


def _inherited(hyper: tuple) -> tuple:
    """The recorded choices, with a method that has none of its own starting from those of
    the method its search builds on (`Method.search_base`), as its search would."""
    chosen = dict(hyper)
    for name, method in METHODS.items():
        if name not in chosen and method.search_base in chosen:
            chosen[name] = chosen[method.search_base]
    return tuple(sorted(chosen.items()))


def default_config(task, quick: bool = False, ablation: str | None = None,
                   hyperparameters=None, **changes) -> SweepConfig:
    """The task's own protocol (`Task.protocol`), full or quick, on the recorded search
    choices (or those in the file `hyperparameters`), with `changes` to SweepConfig fields.

    An `ablation` (a key of `Task.ablations()`) runs only its methods, with its settings
    changed, on the hyper-parameters of its own search when one is recorded, else on the main
    search's.
    """
    task = get_task(task)
    protocol = dict(task.protocol(quick))
    task_changes = dict(protocol.pop("task", ()))
    if task_changes:
        task = dataclasses.replace(task, **task_changes)
    settings = protocol.pop("settings", "measured")
    if settings not in ("measured", "library"):
        raise MixiocError(f"{task.name}'s protocol: settings is 'measured' or 'library', not "
                          f"{settings!r}")
    unknown = set(protocol) - {field.name for field in dataclasses.fields(SweepConfig)}
    if unknown:
        raise MixiocError(f"{task.name}'s protocol names settings a sweep does not have: "
                          f"{', '.join(sorted(unknown))}")
    base = dict(MEASURED_SETTINGS) if settings == "measured" else {}
    fit = FitConfig().replace(**{**base, **dict(protocol.pop("fit", ()))})
    hyper = _inherited(recorded_hyper(task, path=hyperparameters))
    config = SweepConfig(task=task, fit=fit, hyper=hyper, **protocol)
    if ablation is not None:
        ablations = task.ablations()
        if ablation not in ablations:
            known = ", ".join(ablations) or "none"
            raise MixiocError(f"unknown ablation {ablation!r} for {task.name}; choose from "
                              f"{known}")
        methods, changed, *based_on = ablations[ablation]
        # An ablation built on another (joint on squashed) starts from that one's choices.
        own = dict(recorded_hyper(task, based_on[0], path=hyperparameters)) if based_on else {}
        own.update(recorded_hyper(task, ablation, path=hyperparameters))
        settings = dict(config.hyper)
        for method in methods:
            base = dict(own.get(method, settings.get(method, ())))
            settings[method] = tuple(sorted({**base, **changed}.items()))
        config = dataclasses.replace(config, methods=methods,
                                     hyper=tuple(sorted(settings.items())),
                                     label=f"ablation {ablation}")
    return dataclasses.replace(config, **changes)


def fit_defaults(task, method) -> FitConfig:
    """What `mixioc fit` starts from for `method` on `task`: the library's defaults (not
    `MEASURED_SETTINGS`), the task protocol's own fit settings (a mini-batch size), and the
    task's recorded search choices for the method."""
    task = get_task(task)
    own = dict(dict(task.protocol()).get("fit", ()))
    hyper = dict(_inherited(recorded_hyper(task)))
    return FitConfig().replace(**own).replace(**dict(hyper.get(get_method(method).name, ())))


def default_search(task) -> SearchConfig:
    """The task's own search protocol (`Task.search_protocol`)."""
    return SearchConfig(**get_task(task).search_protocol())


# --- fitting and evaluating a block ----------------------------------------------------------

class BlockResult(NamedTuple):
    """What `run_block` measured, in the order of its cells."""

    cells: list[Cell]
    returns: np.ndarray
    """Per cell, the returns of each episode, (cells, episodes)."""
    fit_seconds: np.ndarray
    metrics: dict[str, np.ndarray]
    dynamics: tuple[dict, ...] = ()
    """The dynamics table's rows of the block's own dynamic networks (`run_block`)."""


def _demonstrations(task: Task, data, cells: list[Cell]) -> dict:
    """Each (fraction, N, seed) drawn once: methods of one mix and seed share their data."""
    drawn: dict = {}
    for cell in cells:
        key = (cell.fraction, cell.n_pairs, cell.seed)
        if key not in drawn:
            drawn[key] = task.demonstrations(data, cell.fraction, cell.n_pairs, cell.seed)
    return drawn


def _systems(task: Task, config: SweepConfig, cells: list[Cell], demos: list[Demonstrations],
             reads_dynamics: bool):
    """The system of every fit: the known one, the nominal one (for methods that never read
    G), or, for a task without a model, one learned from every transition of each fit's
    draw, good and bad, whichever method fits it (as `mixioc fit --env` learns one from every
    transition of its files). Returns (the systems, the learned dynamic networks by draw
    (fraction, N, seed); empty where none was learned)."""
    known = task.system()
    if not reads_dynamics:
        return task.nominal_system(), {}
    if known is not None:
        return known, {}
    sets: dict = {}
    index = []
    for cell, d in zip(cells, demos, strict=True):
        key = (cell.fraction, cell.n_pairs, cell.seed)
        if key not in sets:
            sets[key] = d
        index.append(list(sets).index(key))
    models = fit_dynamics_many(list(sets.values()), [key[2] for key in sets], config.dynamics,
                               task.periods)
    learned = {key: take(models, i) for i, key in enumerate(sets)}
    systems = [model.as_system(task.control_cost, task.tau, task.control_bounds, dt=task.dt)
               for model in learned.values()]
    return [systems[i] for i in index], learned


def _encoded(task: Task, cells: list[Cell], drawn: dict):
    """Each cell's demonstrations as its fits see them: as drawn, or, for a task whose
    states are observations, in the latent of an encoder learned from every frame of the
    cell's draw, whichever method fits it (one per draw, as the dynamics). Returns
    (demonstrations per cell, encoder per cell or None)."""
    demos = [drawn[(c.fraction, c.n_pairs, c.seed)] for c in cells]
    if task.encoder_config is None:
        return demos, None
    sets: dict = {}
    index = []
    for cell, d in zip(cells, demos, strict=True):
        key = (cell.fraction, cell.n_pairs, cell.seed)
        if key not in sets:
            sets[key] = d
        index.append(list(sets).index(key))
    stacked = fit_encoders(list(sets.values()), [key[2] for key in sets], task.encoder_config)
    encoders = [take(stacked, i) for i in range(len(sets))]
    latent: dict = {}  # a search repeats a cell at every grid point: encode its pairs once
    for i, d in zip(index, demos, strict=True):
        if i not in latent:
            latent[i] = encoded(encoders[i], d)
    return [latent[i] for i in index], [encoders[i] for i in index]


def fit_block(config: SweepConfig, data, cells: list[Cell], configs: list[FitConfig]):
    """Fit every cell (one N) with its config, one program per trainer. Returns (policies,
    the position in `cells` of each fit in the policies' order, fit seconds per fit, the
    dynamic networks learned on the way, by training set as `_systems` keys them). Cells may
    repeat (a search fits one cell at many grid points): each position is its own fit. On a
    task whose states are observations each policy is an `EncodedPolicy`."""
    task = config.task
    started = time.perf_counter()
    demos, encoders = _encoded(task, cells, _demonstrations(task, data, cells))
    encoding = time.perf_counter() - started
    by_trainer: dict = {}  # one program per trainer and number of training pairs (the
    for position, cell in enumerate(cells):  # user mixes' shares add pairs to N)
        method = get_method(cell.method)
        size = method.training_pairs(demos[position]).n if method.trainer.iterative else 0
        by_trainer.setdefault((method.trainer, size), []).append(position)
    policies, order, seconds, learned = [], [], [], {}
    for (trainer, _), positions in by_trainer.items():
        group = [cells[i] for i in positions]
        started = time.perf_counter()
        systems, models = _systems(task, config, group, [demos[i] for i in positions],
                                   trainer.reads_dynamics)
        learned.update(models)
        learning = time.perf_counter() - started
        stacked, info = fit_stack(systems, [demos[i] for i in positions],
                                  [c.method for c in group], [c.seed for c in group],
                                  [configs[i] for i in positions])
        if encoders is not None:
            stacked = EncodedPolicy(stack([encoders[i] for i in positions]), stacked)
        policies.append(stacked)
        order += positions
        seconds += [item["fit_seconds"] + learning / len(group) + encoding / len(cells)
                    for item in info]
    return policies, order, np.asarray(seconds), learned


def probe_scores(policies, observations: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Per fit of `EncodedPolicy` stacks, a linear probe's R^2 from its encoder's latent to
    each target on held-out observations (`mixioc.core.encoder.probe_r2`): (fits, k)."""
    scores = []
    for policy in policies:
        for j in range(policy.count):
            scores.append(probe_r2(encode(take(policy.encoders, j), observations), targets))
    return np.asarray(scores)


def policy_errors(policies, test: Demonstrations) -> np.ndarray:
    """Per fit, the RMS difference (over pairs and control dimensions) from the expert's
    controls at held-out expert states."""
    fits = sum(p.count for p in policies)
    states = jnp.asarray(np.tile(test.states, (fits, 1)), jnp.float32)
    controls = np.asarray(PolicyChain(tuple(policies))(states)).reshape(fits, test.n, -1)
    return np.sqrt(np.mean((controls - test.controls[None]) ** 2, axis=(1, 2)))


def fit_g_errors(policies, reference) -> np.ndarray:
    """Per fit, its own learned G (a joint fit's refined one) against the simulator's at the
    held-out expert states of `reference` (`dynamics_reference`), relative
    (`control_matrix_error`); NaN for a fit with no dynamic network of its own (BC) or where
    the simulator's G is not known."""
    errors = []
    for policy in policies:
        for j in range(policy.count):
            if reference is None or reference[1] is None or not getattr(policy, "per_fit",
                                                                         False):
                errors.append(float("nan"))
                continue
            model = take(policy.system, j).dynamics
            errors.append(control_matrix_error(model, reference[1], reference[0][0].states))
    return np.asarray(errors)


def run_block(config: SweepConfig, data, cells: list[Cell], split: str = "test",
              episodes: int | None = None, configs: list[FitConfig] | None = None,
              dynamics=None) -> BlockResult:
    """Fit and evaluate one block of cells: a pure function of (config, task data, cells).
    With `dynamics` (a `dynamics_reference`), also the dynamics table's rows of the dynamic
    networks the block learned (`_tabled`)."""
    if configs is None:
        configs = [config.fit_config(cell.method) for cell in cells]
    policies, order, seconds, learned = fit_block(config, data, cells, configs)
    tabled = []
    if dynamics is not None and split == "test":
        tabled = dynamics_rows(config.task, dynamics, _tabled(config, learned))
    returns = config.task.evaluate(data, policies, episodes or config.episodes, split)
    metrics = {}
    if "policy_error" in config.task.metrics and split == "test":  # held-out test pairs
        metrics["policy_error"] = policy_errors(policies, config.task.held_out(data)[0])
    if "fit_g_error" in config.task.metrics and split == "test":
        reference = dynamics if dynamics is not None else dynamics_reference(config, data)
        metrics["fit_g_error"] = fit_g_errors(policies, reference)
    probe = config.task.probe_targets(data) if split == "test" else None
    if probe is not None:
        scores = probe_scores(policies, *probe)
        names = [m for m in config.task.metrics if m.startswith("probe_")]
        metrics.update({name: column for name, column in zip(names, scores.T, strict=True)})
    # fit_block groups the cells by trainer; give the results back in the cells' order.
    rows = np.argsort(order)
    return BlockResult(list(cells), returns[rows], seconds[rows],
                       {name: values[rows] for name, values in metrics.items()}, tuple(tabled))


# --- the sweep -------------------------------------------------------------------------------

def _share(fraction) -> float:
    """A sub-optimal share as the tables write it (two decimals), so cells and rows agree."""
    return float(f"{float(fraction):.2f}")


def _cell_key(row) -> tuple:
    return (row["method"], _share(row["suboptimal_fraction"]), int(row["n_pairs"]),
            int(row["seed"]))


def _dynamics_key(row) -> tuple:
    return (_share(row["suboptimal_fraction"]), int(row["n_pairs"]), int(row["seed"]))


def result_columns(task: Task) -> tuple[str, ...]:
    """The results table's columns: the cell, its return and score, the task's metrics and
    the fit's wall time."""
    return BASE_COLUMNS + tuple(task.metrics) + ("fit_seconds",)


def read_references(path: str | Path) -> dict | None:
    """A sweep folder's recorded references (expert and random returns), or None where the
    file is missing or damaged (then they are measured again)."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        refs = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    def finite_mean(side) -> bool:
        mean = side.get("mean") if isinstance(side, dict) else None
        return (isinstance(mean, int | float) and not isinstance(mean, bool)
                and math.isfinite(mean))

    ok = isinstance(refs, dict) and all(finite_mean(refs.get(side))
                                        for side in ("expert", "random"))
    return refs if ok else None


def _references(task: Task, data, config: SweepConfig, out: Path) -> dict:
    path = out / "references.json"
    refs = read_references(path)
    if refs is not None:
        return refs
    refs = task.references(data, config.episodes, "test")
    atomic_write_text(path, json.dumps(refs, indent=2))
    return refs


def control_matrix_error(model, true_g: np.ndarray, states) -> float:
    """The learned one-step G_nu against the simulator's at `states`: the RMS over states of
    ||G_nu - G||_F, relative to the RMS of ||G||_F."""
    learned = np.asarray(jax.vmap(model.control_matrix)(jnp.asarray(states, jnp.float32)))
    miss = np.sum((learned - true_g) ** 2, axis=(1, 2)).mean()
    return float(np.sqrt(miss / np.sum(true_g ** 2, axis=(1, 2)).mean()))


def dynamics_columns(task: Task) -> tuple[str, ...]:
    """The dynamics table's columns: the cell, the next-state errors, the task's extras."""
    return DYNAMICS_COLUMNS + tuple(task.dynamics_metrics)


def dynamics_reference(config: SweepConfig, data):
    """What the dynamics table measures the dynamic networks against: (the held-out optimal and
    sub-optimal pairs, the true G at the optimal ones' states or None), or None where the
    sweep keeps no dynamics table."""
    task = config.task
    # An observed task's dynamics live in each fit's own latent: no common table of them.
    if task.system() is not None or not config.dynamics_fractions or (
            task.encoder_config is not None):
        return None
    held_out = task.held_out(data)
    if held_out is None:
        return None
    true_g = None
    if "g_error" in task.dynamics_metrics:
        true_g = task.true_control_matrix(data, held_out[0].states, held_out[0].controls)
    return held_out, true_g


def dynamics_rows(task: Task, reference, measured) -> list[dict]:
    """The dynamics table's rows for `measured`, ((fraction, N, seed, dynamic network), ...),
    against `reference` (`dynamics_reference`)."""
    held_out, true_g = reference
    rows = []
    for f, n, s, model in measured:
        errors = [float(prediction_error(model, t.states, t.controls, t.next_states).mean())
                  for t in held_out]
        row = {"task": task.name, "suboptimal_fraction": f"{f:.2f}", "n_pairs": n,
               "seed": s, "error_optimal": f"{errors[0]:.6f}",
               "error_suboptimal": f"{errors[1]:.6f}"}
        if true_g is not None:
            row["g_error"] = f"{control_matrix_error(model, true_g, held_out[0].states):.6f}"
        rows.append(row)
    return rows


def _tabled(config: SweepConfig, learned: dict) -> list[tuple]:
    """Of the dynamic networks a block learned (`_systems`' keys), those the dynamics table
    measures, as (fraction, N, seed, network): a training set of one of its shares (exactly:
    0.126 is not the table's 0.13, though both are written 0.13) at one of its N. Each set
    is a whole draw, the table's draw at that share, so the table need not fit it again. The
    rows equal those `run_dynamics` would fit where a vmapped fit's digits do not depend on
    how many fits run beside it, as measured on this
    project's CPU (tests/test_experiments.py); that is not guaranteed on every backend."""
    shares = {float(f) for f in config.dynamics_fractions}
    chosen: dict = {}
    for (f, n, s), model in learned.items():
        if n in config.n_pairs and float(f) in shares:
            chosen.setdefault((_share(f), n, s), (f, n, s, model))
    return list(chosen.values())


def run_dynamics(config: SweepConfig, data, out: Path, progress: bool = True,
                 reference=None) -> list[dict]:
    """The dynamic network's next-state error on held-out optimal and sub-optimal pairs,
    per (N, training mix, seed) (the paper's Fig. 2a), and where the task knows the true G
    (`dynamics_metrics` 'g_error'), the learned G's relative error at the held-out expert
    states; resumable like the returns. `run_sweep` fills most of the table from the
    blocks' own networks; this fits the rows still missing (`reference`: a
    `dynamics_reference` already made)."""
    task = config.task
    reference = reference or dynamics_reference(config, data)
    if reference is None:
        return []
    table = ResultTable(out / task.outputs["dynamics"], dynamics_columns(task), _dynamics_key)
    bar = tqdm(total=len(config.n_pairs), desc=f"{task.name} dynamics", unit="N",
               disable=not progress)
    for n in config.n_pairs:
        cells = [(f, s) for f in config.dynamics_fractions for s in config.seeds
                 if (_share(f), n, s) not in table.done]
        if cells:
            sets = [task.demonstrations(data, f, n, s) for f, s in cells]
            models = fit_dynamics_many(sets, [s for _, s in cells], config.dynamics, task.periods)
            table.add(dynamics_rows(task, reference, [(f, n, s, take(models, i))
                                                      for i, (f, s) in enumerate(cells)]))
        bar.update(1)
    bar.close()
    return sorted(table.rows, key=_dynamics_key)


def run_sweep(config: SweepConfig, out_dir, progress: bool = True,
              executor: Executor | None = None) -> dict:
    """Run (or resume) the sweep into `out_dir`: the results table, the dynamics table (tasks
    that learn their dynamics), summary.json, table.md and the figures. Returns the summary.
    `executor` runs the blocks (default `LocalExecutor`; `RayExecutor` for a cluster): the
    table is the same either way. The dynamics table (tasks that learn their dynamics) is
    measured on the blocks' own dynamic networks where a block learned its training set,
    and fitted afresh (`run_dynamics`) only where none did, so no set is fitted twice."""
    config.validate()
    task = config.task
    out = Path(out_dir)
    claim(out, config.digest(), {"config": dataclasses.asdict(config), "draws": task.draws()})
    data = task.prepare(out, progress, seeds=config.seeds)
    task.check_pairs(data, [(n, f) for n in config.n_pairs for f in config.dynamics_fractions]
                     + [(c.n_pairs, c.fraction) for c in config.cells()])
    refs = _references(task, data, config, out)
    reference = dynamics_reference(config, data)
    dynamics = None
    if reference is not None:
        dynamics = ResultTable(out / task.outputs["dynamics"], dynamics_columns(task),
                               _dynamics_key)
    table = ResultTable(out / task.outputs["returns"], result_columns(task), _cell_key)
    spread = refs["expert"]["mean"] - refs["random"]["mean"]
    blocks = []
    # Largest N first: its block takes longest, so with blocks running side by side
    # (`LocalExecutor`'s threads, a cluster) the last to finish is a short one.
    for n in sorted(config.all_pairs(), reverse=True):
        pending = [c for c in config.block(n) if
                   (c.method, _share(c.fraction), c.n_pairs, c.seed) not in table.done]
        if pending:
            blocks.append(pending)
    bar = tqdm(total=len(config.cells()), initial=len(config.cells()) - sum(map(len, blocks)),
               disable=not progress, desc=f"{task.name} sweep", unit="fit")
    # A block's dynamic networks fill the dynamics table's rows of their training sets;
    # run_dynamics then fits only the rows no block learned (other shares, a resumed run).
    results = (executor or LocalExecutor()).map(
        functools.partial(run_block, config, data, dynamics=reference), blocks)
    with contextlib.closing(results):  # an error here starts no further block
        for block, result in results:
            bar.set_postfix_str(f"N={block[0].n_pairs}")
            table.add(_rows(result, refs, spread))
            if dynamics is not None:
                dynamics.add(result.dynamics)
            bar.update(len(block))
    bar.close()
    measured = run_dynamics(config, data, out, progress, reference)
    summary = summarise(table.rows, refs, config, measured)
    if "policy_error" in task.metrics:
        held_out = task.held_out(data)
        summary["control_rms"] = float(np.sqrt(np.mean(held_out[0].controls ** 2)))
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    atomic_write_text(out / "table.md", markdown_table(summary))
    from mixioc.experiments.plots import (  # matplotlib only when plotting
        plot_dynamics_error,
        plot_paired,
        plot_returns,
    )

    plot_returns(summary, out / task.outputs["returns_figure"], config.panels)
    if summary["paired"]:
        plot_paired(summary, out / task.outputs["paired_figure"])
    if summary["dynamics"]:
        plot_dynamics_error(summary, out / task.outputs["dynamics_figure"])
    return summary


def _rows(result: BlockResult, refs: dict, spread: float) -> list[dict]:
    rows = []
    means = result.returns.mean(axis=1)
    for i, cell in enumerate(result.cells):
        value = means[i]
        row = {"method": cell.method, "suboptimal_fraction": f"{cell.fraction:.2f}",
               "n_pairs": cell.n_pairs, "seed": cell.seed, "average_return": f"{value:.4f}",
               "normalized_score": f"{(value - refs['random']['mean']) / spread:.4f}"}
        for name, values in result.metrics.items():
            row[name] = f"{values[i]:.4f}"
        row["fit_seconds"] = f"{result.fit_seconds[i]:.3f}"
        rows.append(row)
    return rows


# --- summaries -------------------------------------------------------------------------------

def summarise(rows: list[dict], refs: dict, config: SweepConfig,
              dynamics_rows: list[dict] | None = None) -> dict:
    """Per (method, mix, N): mean and std over seeds of the average return, the mean
    normalised score with its 95% bootstrap interval over seeds, the failing seeds, the mean
    fit time and the task's metrics; the paired differences of `config.comparisons`; per
    (training mix, N), the dynamics' errors."""
    metrics = tuple(config.task.metrics)
    groups: dict = {}
    for r in rows:
        key = (r["method"], float(r["suboptimal_fraction"]))
        groups.setdefault(key, {}).setdefault(int(r["n_pairs"]), []).append(
            [float(r["average_return"]), float(r["normalized_score"]), float(r["fit_seconds"])]
            + [float(r[name]) for name in metrics])
    lines = []
    for (method, fraction), by_n in sorted(groups.items()):
        points = []
        for n in sorted(by_n):
            values = np.array(by_n[n])
            low, high = bootstrap_ci(values[:, 1])
            point = {"n_pairs": n, "mean": float(values[:, 0].mean()),
                     "std": float(values[:, 0].std()), "seeds": len(values),
                     "normalized": float(values[:, 1].mean()), "normalized_ci": [low, high],
                     "failing": failing(values[:, 1]),
                     "fit_seconds": float(values[:, 2].mean())}
            point.update({name: float(values[:, 3 + i].mean())
                          for i, name in enumerate(metrics)})
            points.append(point)
        lines.append({"method": method, "suboptimal_fraction": fraction,
                      "label": get_method(method).display(fraction), "points": points})
    dynamics: dict = {}
    measured = ("error_optimal", "error_suboptimal") + tuple(config.task.dynamics_metrics)
    for r in dynamics_rows or []:
        dynamics.setdefault(float(r["suboptimal_fraction"]), {}).setdefault(
            int(r["n_pairs"]), []).append([float(r.get(name) or "nan") for name in measured])
    dynamics_lines = []
    for fraction, by_n in sorted(dynamics.items()):
        points = []
        for n, values in sorted(by_n.items()):
            v = np.array(values)
            point = {"n_pairs": n, "optimal_mean": float(v[:, 0].mean()),
                     "optimal_std": float(v[:, 0].std()),
                     "suboptimal_mean": float(v[:, 1].mean()),
                     "suboptimal_std": float(v[:, 1].std()), "seeds": len(v)}
            for i, name in enumerate(measured[2:], start=2):
                point.update({f"{name}_mean": float(v[:, i].mean()),
                              f"{name}_std": float(v[:, i].std())})
            points.append(point)
        dynamics_lines.append({"suboptimal_fraction": fraction, "points": points})
    paired = [line for method, baseline in config.comparisons
              if method in config.methods and baseline in config.methods
              for line in _compared(rows, method, baseline, config)]
    dynamics_paired = [line for test in ("optimal", "suboptimal")
                       for line in paired_dynamics(dynamics_rows or [], test)]
    title = config.task.title + (f" ({config.label})" if config.label else "")
    return {"task": config.task.name, "title": title, "references": refs,
            "lines": lines, "dynamics": dynamics_lines, "metrics": list(metrics),
            "episodes": config.episodes, "seeds": list(config.seeds), "paired": paired,
            "paired_dynamics": dynamics_paired, "failing_score": FAILING_SCORE}


def _compared(rows, method: str, baseline: str, config: SweepConfig) -> list[dict]:
    """The paired differences of one comparison: each mix of `method` against the baseline's
    one mix, or with shared draws against the same mix where the baseline ran at it (share 0
    else); a method against itself, each share against share 0 (with shared draws, IOCfOD's
    lines say what the sub-optimal transitions add through its dynamics)."""
    if method == baseline:
        lines = paired_differences(rows, method, baseline, baseline_share=0.0)
        return [line for line in lines if line["suboptimal_fraction"] > 0]
    if not config.shared_draws:
        return paired_differences(rows, method, baseline)
    shares = config.fractions(baseline)
    if len(shares) == 1:
        return paired_differences(rows, method, baseline)
    return [line for share in config.fractions(method)
            for line in paired_differences(rows, method, baseline, share=share,
                                           baseline_share=share if share in shares else 0.0)]


_REFERENCE_NAMES = {"zero": "zero torque"}


def _digits(summary: dict) -> int:
    """Decimals for returns: one for returns of order 10-100 (the pendulum), none from 1000."""
    scale = max(abs(r["mean"]) for r in summary["references"].values())
    return 0 if scale >= 1000 else 1


def markdown_table(summary: dict) -> str:
    """The returns (rows: method and mix; columns: N; cells: mean ± std (normalised score)),
    then each metric, the dynamics' errors where measured, and the normalised scores' 95%
    intervals."""
    digits = _digits(summary)
    ns = sorted({p["n_pairs"] for line in summary["lines"] for p in line["points"]})

    def grid(cell) -> list[str]:
        out = ["| method | " + " | ".join(f"N={n}" for n in ns) + " |",
               "|" + "---|" * (len(ns) + 1)]
        for line in summary["lines"]:
            by_n = {p["n_pairs"]: p for p in line["points"]}
            out.append(f"| {line['label']} | "
                       + " | ".join(cell(by_n[n]) if n in by_n else "" for n in ns) + " |")
        return out

    lines = grid(lambda p: f"{p['mean']:.{digits}f} ± {p['std']:.{digits}f} "
                           f"({p['normalized']:.2f})")
    described = ", ".join(f"{_REFERENCE_NAMES.get(name, name)} {r['mean']:.{digits}f} ± "
                          f"{r['std']:.{digits}f}" for name, r in summary["references"].items())
    lines += ["", f"{summary['title']}; average return over {summary['episodes']} test "
              f"episodes, mean ± std over {len(summary['seeds'])} seeds; (normalised score). "
              f"{described[0].upper()}{described[1:]}."]
    for name in summary.get("metrics", []):
        if name.startswith("probe_"):
            caption = (f"A linear probe's R^2 from each fit's latent to {name[6:]} on held-out "
                       f"observations (fit on half of them, scored on the other half), mean "
                       f"over seeds:")
        elif name == "fit_g_error":
            caption = ("Each fit's own G (a joint fit's refined one) against the simulator's at "
                       "held-out expert states, RMS of ||G_nu - G||_F relative to ||G||_F, "
                       "mean over seeds (nan: no dynamic network of its own):")
        else:
            caption = (f"{name.replace('_', ' ').capitalize()} at held-out expert states (RMS, "
                       f"control units; the expert's controls' own RMS is "
                       f"{summary.get('control_rms', float('nan')):.2f}):")
        lines += ["", caption, ""]
        lines += grid(lambda p, name=name: f"{p[name]:.3f}")
    if summary.get("dynamics"):
        dns = sorted({p["n_pairs"] for line in summary["dynamics"] for p in line["points"]})
        lines += ["", "Next-state L2 error of the dynamic network on held-out pairs, mean ± std "
                  "over seeds:", "",
                  "| sub-optimal share | test set | " + " | ".join(f"N={n}" for n in dns) + " |",
                  "|" + "---|" * (len(dns) + 2)]
        for line in summary["dynamics"]:
            by_n = {p["n_pairs"]: p for p in line["points"]}
            for which in ("optimal", "suboptimal"):
                cells = [f"{by_n[n][which + '_mean']:.3f} ± {by_n[n][which + '_std']:.3f}"
                         if n in by_n else "" for n in dns]
                lines.append(f"| {line['suboptimal_fraction']:.0%} | {which} | "
                             + " | ".join(cells) + " |")
        if "g_error_mean" in summary["dynamics"][0]["points"][0]:
            lines += ["", "The learned G_nu against the simulator's one-step G at the held-out "
                      "expert states, RMS of ||G_nu - G||_F relative to ||G||_F, mean ± std over "
                      "seeds:", "", "| sub-optimal share | " + " | ".join(f"N={n}" for n in dns)
                      + " |", "|" + "---|" * (len(dns) + 1)]
            for line in summary["dynamics"]:
                by_n = {p["n_pairs"]: p for p in line["points"]}
                cells = [f"{by_n[n]['g_error_mean']:.3f} ± {by_n[n]['g_error_std']:.3f}"
                         if n in by_n else "" for n in dns]
                lines.append(f"| {line['suboptimal_fraction']:.0%} | " + " | ".join(cells) + " |")
    lines += ["", "Normalised score, mean over seeds [95% bootstrap interval over seeds]:", ""]
    lines += grid(lambda p: f"{p['normalized']:.2f} {interval_text(p['normalized_ci'])}")
    lines += ["", f"Failing seeds (normalised score below "
              f"{summary.get('failing_score', FAILING_SCORE)}), of the seeds run:", ""]
    lines += grid(lambda p: f"{p.get('failing', 0)} of {p['seeds']}")
    paired = paired_table(summary.get("paired", []))
    if paired:
        lines += ["", paired.rstrip("\n")]
    dynamics = paired_table(summary.get("paired_dynamics", []), what=(
        "the dynamics' next-state error, each mix minus the optimal pairs alone of the same "
        "draw, over seeds: mean [95% bootstrap interval] and seeds above/below (below zero, "
        "the mix predicts better)"), digits=3)
    if dynamics:
        lines += ["", dynamics.rstrip("\n")]
    return "\n".join(lines) + "\n"


# --- the hyper-parameter search --------------------------------------------------------------

def search_order(methods) -> list[str]:
    """The methods to search, each after the method its search builds on (`search_base`)."""
    order: list[str] = []
    pending = [m for m in METHODS if m in methods]
    while pending:
        for name in pending:
            base = METHODS[name].search_base
            if base is None or base in order or base not in pending:
                order.append(name)
                pending.remove(name)
                break
    return order


def search(config: SweepConfig, protocol: SearchConfig | None = None, work=None,
           progress: bool = True, record: Callable | None = None, fixed: dict | None = None,
           prior: dict | None = None, executor: Executor | None = None) -> dict:
    """Choose each method's hyper-parameters by the mean return on validation episodes.

    Every grid point of a method (`Method.search_grid`, on top of its `search_base`'s choice)
    is fit on the protocol's demonstration seeds and scored over its N, seeds and mixes on
    validation episodes; test episodes are never used. `fixed` settings (an ablation's)
    apply under every grid point and are not recorded as choices. `prior` ({method:
    settings}) stands in for choices this search does not make. `record(partial_result)`, if
    given, is called after each method. `executor` runs each method's blocks (one per N;
    default `LocalExecutor`). Returns {"chosen": {method: settings}, "table":
    [...]}.
    """
    protocol = protocol or default_search(config.task)
    task = config.task
    data = task.prepare(work, progress, seeds=protocol.seeds)
    order = search_order(config.methods)
    chosen: dict[str, dict] = {}
    table = []
    bar = tqdm(total=sum(len(METHODS[m].search_grid) for m in order) * len(protocol.n_pairs),
               disable=not progress, desc=f"{task.name} search", unit="setting")
    for name in order:
        method = METHODS[name]
        base = {}
        if method.search_base is not None:
            base = dict(chosen.get(method.search_base,
                                   dict(prior or {}).get(method.search_base, {})))
        fractions = (protocol.fractions or config.suboptimal_fractions
                     if method.uses_suboptimal else (0.0,))
        points = [{**base, **point} for point in method.grid()]
        scores = np.zeros(len(points))
        configs = [config.fit.replace(**{**point, **dict(fixed or {})})
                   for point in points for _ in fractions for _ in protocol.seeds]
        blocks = [[Cell(name, f, n, s) for _ in points for f in fractions
                   for s in protocol.seeds] for n in protocol.n_pairs]
        results = {}
        mapped = (executor or LocalExecutor()).map(
            functools.partial(_validation_block, config, data, protocol.episodes, configs),
            blocks)
        with contextlib.closing(mapped):
            for block, result in mapped:
                results[block[0].n_pairs] = result
                bar.update(len(points))
        for n in protocol.n_pairs:  # in the protocol's order, whatever order they came in
            result = results[n]
            per_point = result.returns.mean(axis=1).reshape(len(points), -1).mean(axis=1)
            scores += per_point / len(protocol.n_pairs)
            for point, value in zip(points, per_point, strict=True):
                table.append({"method": name, "n_pairs": n, **point,
                              "validation_return": float(value)})
        chosen[name] = points[int(np.argmax(scores))]
        if record is not None:
            record({"chosen": dict(chosen), "table": list(table)})
    bar.close()
    return {"chosen": chosen, "table": table}


def _validation_block(config: SweepConfig, data, episodes: int, configs: list[FitConfig],
                      cells: list[Cell]) -> BlockResult:
    """One N of a method's search: every grid point's fits, on validation episodes."""
    return run_block(config, data, cells, "validation", episodes, configs)


def run_search(task, path, quick: bool = False, ablation: str | None = None,
               progress: bool = True, hyperparameters=None, protocol: SearchConfig | None = None,
               config: SweepConfig | None = None, command: str | None = None,
               executor: Executor | None = None) -> dict:
    """Run `search` and record its choices, whole table and cost in the JSON file `path`
    (never the package's record) under the task's name (and ablation), merged with what the
    file holds. With an `ablation`, only its methods are searched, with its settings fixed.
    A method whose search builds on one that is not searched (an ablation's, or a `config`
    with fewer methods) starts from the choices of `hyperparameters` (default the package's
    record)."""
    path = Path(path)
    if path.resolve() == RECORDED.resolve():
        raise MixiocError(f"{RECORDED} is the package's read-only record; write the search to "
                          f"a file of your own")
    started = time.perf_counter()
    base = config or default_config(task, quick, ablation, hyperparameters)
    config = dataclasses.replace(base, hyper=())
    name = config.task.name
    fixed = config.task.ablations()[ablation][1] if ablation else {}
    prior = {m: dict(v) for m, v in recorded_hyper(config.task, path=hyperparameters)}
    key = name + (f"/{ablation}" if ablation else "")
    protocol = protocol or default_search(config.task)
    work = default_cache_dir() / "search" / config.task.slug

    def existing() -> dict:
        if not path.is_file():
            return {}
        try:
            recorded = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            recorded = None
        if not isinstance(recorded, dict):
            raise MixiocError(f"{path} exists and is not a hyper-parameter record; give "
                              f"another --out (nothing of it is overwritten)")
        return recorded

    # Refuse a foreign file before the search, not after it; what it held under this key is
    # what this search's partial and final records build on.
    before = existing().get(key)

    def record(result):
        result["seconds"] = time.perf_counter() - started
        result["command"] = command or f"mixioc search {name}"
        result["protocol"] = dataclasses.asdict(protocol)
        recorded = existing()
        recorded[key] = _merged_search(before, result)
        atomic_write_text(path, json.dumps(recorded, indent=1) + "\n")

    result = search(config, protocol, work, progress, record, fixed, prior, executor)
    record(result)
    return result


def _merged_search(old, new: dict) -> dict:
    """A search of some methods (`mixioc search --methods`) on top of an earlier record under
    the same key: the methods it searched are replaced (choices and table rows), the others
    kept; the costs add up and the commands are listed in order. A search of every method the
    record holds, or one under another protocol (its scores are not comparable), replaces the
    record whole."""
    searched = set(new["chosen"])
    same_protocol = isinstance(old, dict) and old.get("protocol") == json.loads(
        json.dumps(new["protocol"]))  # as the file holds it: lists, not tuples
    if not same_protocol or not isinstance(old.get("chosen"), dict) or set(
            old["chosen"]) <= searched:
        return new
    chosen = {m: v for m, v in old["chosen"].items() if m not in searched} | new["chosen"]
    table = [row for row in old.get("table", []) if row.get("method") not in searched]
    commands = old.get("commands") or [old.get("command")]
    return {"chosen": chosen, "table": table + new["table"],
            "seconds": float(old.get("seconds", 0.0)) + new["seconds"],
            "command": new["command"], "commands": [*commands, new["command"]],
            "protocol": new["protocol"]}


def read_results(path: Path, task: Task) -> list[dict]:
    """A sweep's results table, checked against the task's columns."""
    return read_rows(Path(path), result_columns(task))
