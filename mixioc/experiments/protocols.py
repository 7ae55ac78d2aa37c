"""A task's protocols as configurations: the recorded search choices, the sweep a task runs
by default (`default_config`, with its ablations), and what `mixioc fit` starts from
(`fit_defaults`).

The order in which a sweep's fit settings are resolved: FitConfig's defaults, then
`MEASURED_SETTINGS` (unless the protocol runs on the library's defaults), the task protocol's
"fit" entry, the recorded search choices (`hyperparameters.json`), an ablation's changes.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from mixioc.core.config import FitConfig
from mixioc.core.errors import MixiocError
from mixioc.core.methods import METHODS, get_method
from mixioc.experiments.config import SearchConfig, SweepConfig
from mixioc.experiments.task_protocols import (
    ablations,
    search_protocol,
    settings_key,
    sweep_protocol,
)
from mixioc.tasks.registry import get_task

RECORDED = Path(__file__).with_name("hyperparameters.json")
"""The package's recorded search choices (read-only), keyed by task name (and ablation):
what `default_config` uses. `mixioc search` writes to a file the user names."""


MEASURED_SETTINGS = (("squashed", False), ("joint_dynamics", False),
                     ("stratified_batches", False), ("suboptimal_in_normaliser", True),
                     ("suboptimal_in_regulariser", True), ("margin", 1.0))
"""The settings every sweep protocol recorded before issue 30 ran with, where the library's
defaults have since changed (to the squashed policy and the joint fit on a learned system,
sub-optimal pairs that reach a value fit through L- alone, and the hinge's margin 0.1): those
protocols keep them (a recorded search's choice still overrides them),
so their tables stand as measured. A protocol whose `settings` is "library" runs on the
library's defaults instead, as `mixioc fit` does (`fit_defaults`)."""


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
    its settings from (`task_protocols.settings_key`)."""
    own = dict(chosen_hyper(task.name, ablation, path))
    if settings_key(task) == task.name:
        return tuple(sorted(own.items()))
    base = dict(chosen_hyper(settings_key(task), ablation, path))
    return tuple(sorted((base | own).items()))


def check_record(task, path, ablation: str | None = None) -> None:
    """Refuse a hyper-parameter file that holds no choices for `task`: none under its name or
    the one it takes its settings from (`task_protocols.settings_key`), with or without
    `ablation`. Read as it stands, it would leave every method on FitConfig's defaults."""
    task = get_task(task)
    names = dict.fromkeys((task.name, settings_key(task)))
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


OLD_TASK_MEMBERS = ("protocol", "search_protocol", "ablations", "outputs",
                    "hyperparameter_key")
"""The protocol members `Task` had before they moved to `task_protocols`: a task class that
still defines one is refused, rather than having its protocol silently ignored."""


def check_task_protocol(task) -> None:
    """Refuse, in one line, a task whose class still defines a protocol member `Task` no
    longer reads (`OLD_TASK_MEMBERS`): its protocol belongs in `task_protocols`."""
    old = [name for name in OLD_TASK_MEMBERS if hasattr(type(task), name)]
    if old:
        raise MixiocError(
            f"{type(task).__name__} defines {', '.join(old)}, which Task no longer reads: "
            "register them with mixioc.experiments.task_protocols (sweep_protocol, "
            "search_protocol, ablations, outputs, settings_key .register)")


def default_config(task, quick: bool = False, ablation: str | None = None,
                   hyperparameters=None, **changes) -> SweepConfig:
    """The task's own protocol (`task_protocols.sweep_protocol`), full or quick, on the
    recorded search choices (or those in the file `hyperparameters`), with `changes` to
    SweepConfig fields.

    An `ablation` (a key of `task_protocols.ablations(task)`) runs only its methods, with its
    settings changed, on the hyper-parameters of its own search when one is recorded, else on
    the main search's.
    """
    task = get_task(task)
    check_task_protocol(task)
    protocol = dict(sweep_protocol(task, quick))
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
    fit = base_fit(settings, protocol.pop("fit", ()))
    hyper = _inherited(recorded_hyper(task, path=hyperparameters))
    config = SweepConfig(task=task, fit=fit, hyper=hyper, **protocol)
    if ablation is not None:
        named = ablations(task)
        if ablation not in named:
            known = ", ".join(named) or "none"
            raise MixiocError(f"unknown ablation {ablation!r} for {task.name}; choose from "
                              f"{known}")
        methods, changed, *based_on = named[ablation]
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


def base_fit(settings: str, protocol_fit=()) -> FitConfig:
    """The settings every fit of a sweep or of `mixioc fit` starts from, before a method's
    recorded choices: `FitConfig`'s defaults, then `MEASURED_SETTINGS` for a recorded sweep
    (`settings` 'measured'; 'library' keeps the library's defaults), then the task
    protocol's "fit" entry. The one place both paths resolve them (the order in full:
    `mixioc.experiments.fitting`)."""
    base = dict(MEASURED_SETTINGS) if settings == "measured" else {}
    return FitConfig().replace(**{**base, **dict(protocol_fit)})


def fit_defaults(task, method) -> FitConfig:
    """What `mixioc fit` starts from for `method` on `task`: `base_fit` on the library's
    defaults (not `MEASURED_SETTINGS`) with the task protocol's own fit settings (a
    mini-batch size), and the task's recorded search choices for the method, as a sweep's
    `SweepConfig.fit_config` adds them."""
    task = get_task(task)
    check_task_protocol(task)
    fit = base_fit("library", dict(sweep_protocol(task)).get("fit", ()))
    hyper = dict(_inherited(recorded_hyper(task)))
    return fit.replace(**dict(hyper.get(get_method(method).name, ())))


def default_search(task) -> SearchConfig:
    """The task's own search protocol (`task_protocols.search_protocol`)."""
    task = get_task(task)
    check_task_protocol(task)
    return SearchConfig(**search_protocol(task))
