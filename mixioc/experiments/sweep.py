"""The sweep loop: every block of a `SweepConfig` fit, evaluated and written into a table that
is rewritten atomically after every block, so that an interrupted sweep started again resumes
where it stopped. An executor decides only where blocks run; the table is the same either
way.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from mixioc.core.io import atomic_write_text
from mixioc.experiments.blocks import BlockResult, run_block
from mixioc.experiments.config import SweepConfig, share_key
from mixioc.experiments.dynamics_table import (
    dynamics_reference,
    open_table,
    run_dynamics,
)
from mixioc.experiments.executors import Executor, LocalExecutor
from mixioc.experiments.records import (
    ResultTable,
    claim,
    code_version,
    cpu_model,
    cpu_vector_extensions,
    read_rows,
    record_invocation,
    utc_now,
)
from mixioc.experiments.report import markdown_table, summarise
from mixioc.experiments.task_protocols import outputs
from mixioc.tasks.base import Task

BASE_COLUMNS = ("method", "suboptimal_fraction", "n_pairs", "seed", "average_return",
                "normalized_score")


def _cell_key(row) -> tuple:
    return (row["method"], share_key(row["suboptimal_fraction"]), int(row["n_pairs"]),
            int(row["seed"]))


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


def run_sweep(config: SweepConfig, out_dir, progress: bool = True,
              executor: Executor | None = None, command: str | None = None) -> dict:
    """Run (or resume) the sweep into `out_dir`: the results table, the dynamics table (tasks
    that learn their dynamics), summary.json, table.md and the figures. Returns the summary.
    `executor` runs the blocks (default `LocalExecutor`; `RayExecutor` for a cluster): the
    table is the same either way. The dynamics table (tasks that learn their dynamics) is
    measured on the blocks' own dynamic networks where a block learned its training set,
    and fitted afresh (`run_dynamics`) only where none did, so no set is fitted twice.

    Each start that finishes appends to out/runs.json what it did (`records.record_invocation`):
    `command`, the command line that started it where one did; the commit; the CPU and its
    vector extensions; when it
    started and finished; the seconds spent on the pools and on the sweep; the fits it ran."""
    config.validate()
    task = config.task
    files = outputs(task)
    out = Path(out_dir)
    claim(out, config.digest(), {"config": dataclasses.asdict(config), "draws": task.draws()})
    # The code that runs is the code at the start: files edited meanwhile are not loaded.
    started, clock, version = utc_now(), time.perf_counter(), code_version()
    data = task.prepare(out, progress, seeds=config.seeds)
    prepared = time.perf_counter()
    task.check_pairs(data, [(n, f) for n in config.n_pairs for f in config.dynamics_fractions]
                     + [(c.n_pairs, c.fraction) for c in config.cells()])
    refs = _references(task, data, config, out)
    reference = dynamics_reference(config, data)
    dynamics = open_table(task, out) if reference is not None else None
    table = ResultTable(out / files["returns"], result_columns(task), _cell_key)
    spread = refs["expert"]["mean"] - refs["random"]["mean"]
    blocks = []
    # Largest N first: its block takes longest, so with blocks running side by side
    # (`LocalExecutor`'s threads, a cluster) the last to finish is a short one.
    for n in sorted(config.all_pairs(), reverse=True):
        pending = [c for c in config.block(n) if
                   (c.method, share_key(c.fraction), c.n_pairs, c.seed) not in table.done]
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
    measured = run_dynamics(config, data, out, progress, reference, dynamics)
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

    plot_returns(summary, out / files["returns_figure"], config.panels)
    if summary["paired"]:
        plot_paired(summary, out / files["paired_figure"])
    if summary["dynamics"]:
        plot_dynamics_error(summary, out / files["dynamics_figure"])
    record_invocation(out, {"command": command, **version, "cpu": cpu_model(),
                            "cpu_vector_extensions": cpu_vector_extensions(),
                            "started": started, "finished": utc_now(),
                            "prepare_seconds": round(prepared - clock, 1),
                            "sweep_seconds": round(time.perf_counter() - prepared, 1),
                            "fits": sum(map(len, blocks))})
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


def read_results(path: Path, task: Task) -> list[dict]:
    """A sweep's results table, checked against the task's columns."""
    return read_rows(Path(path), result_columns(task))
