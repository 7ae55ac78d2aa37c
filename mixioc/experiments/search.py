"""The hyper-parameter search: every method's grid scored on validation episodes only, with
demonstration seeds the sweep never uses; its choices recorded in a file the user names."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from mixioc.core.config import FitConfig
from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_text, default_cache_dir
from mixioc.core.methods import METHODS
from mixioc.experiments.blocks import BlockResult, run_block
from mixioc.experiments.config import Cell, SearchConfig, SweepConfig
from mixioc.experiments.executors import Executor, LocalExecutor
from mixioc.experiments.protocols import RECORDED, default_config, default_search, recorded_hyper
from mixioc.experiments.task_protocols import ablations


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
    fixed = ablations(config.task)[ablation][1] if ablation else {}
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
