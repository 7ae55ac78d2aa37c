"""Results pages generated from committed raw data, so that no number on them is typed.

A page is a template, `DATA/PAGE/page.md`, in which each line `<!-- run NAME -->` stands for
what the run folder `DATA/PAGE/NAME/` holds: what `mixioc reproduce` wrote (`returns.csv`,
`dynamics.csv`, `references.json`, `summary.json`, `sweep.json`) and `meta.json` (the command,
the commit, the date, the CPU and the wall time). `build_pages` writes `PAGES/PAGE.md` with
each such line replaced by a block:

* the run's record: command, commit, date, CPU, wall time;
* every table of the sweep, recomputed from the per-seed rows by the code that wrote its
  `table.md` (`report.summarise`, `report.markdown_table`), with the sweep configuration
  that the recorded command gives on this code (`config_of`);
* the interquartile mean of the normalised score with its bootstrap interval over seeds, and
  the probability of improvement of each comparison's method over its baseline (rliable's
  statistics, by `scipy.stats.bootstrap`);
* the figures, drawn afresh from the recomputed summary: the returns, the paired
  differences, and where the sweep learned dynamics their error (Fig. 2a).

A line `<!-- profile N RUN RUN ... -->` stands for several of the page's runs at one N:
each method's interquartile mean over all their seeds with a stratified bootstrap interval,
and its performance profile (`profile_block`).

Where the command on this code gives a sweep digest other than the run's (`sweep.json`), the
block says so: the run's settings are no longer the code's, and the run should be made again.
The expert controls' RMS at the held-out states (a property of the task's pools, which are not
committed) is read from the run's `summary.json`.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import re
from collections.abc import Callable
from pathlib import Path

from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_text
from mixioc.core.methods import get_method
from mixioc.experiments.config import SweepConfig
from mixioc.experiments.paired import (
    FAILING_SCORE,
    MIN_SEEDS,
    improvement_ci,
    interquartile_mean,
    interval_text,
    iqm_ci,
    performance_profile,
    probability_of_improvement,
    scores_of,
    stratified_iqm_ci,
)
from mixioc.experiments.records import RUNS
from mixioc.experiments.report import markdown_table, summarise
from mixioc.experiments.task_protocols import outputs

RUN_MARKER = re.compile(r"^<!-- run (?P<name>[A-Za-z0-9._-]+) -->$", re.MULTILINE)
"""A template's line that stands for one run folder's block."""

PROFILE_MARKER = re.compile(r"^<!-- profile (?P<n>[0-9]+) (?P<runs>[A-Za-z0-9._ -]+) -->$",
                            re.MULTILINE)
"""A template's line that stands for the performance profiles of several of its runs at one
N (`profile_block`)."""

THRESHOLDS = tuple(round(-0.25 + 0.01 * i, 2) for i in range(141))
"""The profiles' tau, from -0.25 to 1.15."""

TEMPLATE = "page.md"
"""Each page's template, in its data folder."""

RUN_FILES = ("sweep.json", "references.json", "summary.json")
"""What a run folder must hold beside its results table (`returns.csv` or `results.csv`, as
the task names it), `dynamics.csv` where the sweep learned dynamics, and its record:
meta.json, or the runs.json its sweep wrote."""

DATA = Path("docs/results/data")
"""Where the pages' data live in the repository (`mixioc report`'s default)."""

FIGURES = Path("docs/figures/results")
"""Where the pages' figures go (`mixioc report`'s default), a folder per page and run."""

FIGURE_LINK = "../figures/results"
"""`FIGURES` as a page in `docs/results/` links to it."""

LEVEL = 0.05
"""A paired difference whose whole interval lies within +-LEVEL of zero is 'level'."""


ConfigOf = Callable[[str], SweepConfig]
"""The sweep configuration a recorded command line runs on this code."""


@dataclasses.dataclass(frozen=True)
class Run:
    """One run folder, read: its rows, the summary recomputed from them, the configuration
    its command gives on this code, its record (`run_record`), and whether that configuration
    is the run's own (equal sweep digests)."""

    rows: list[dict]
    summary: dict
    config: SweepConfig
    meta: dict
    current: bool


def _csv(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open(newline="") as stream:
        return list(csv.DictReader(stream))


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise MixiocError(f"{path} is unreadable ({error})") from None


def run_record(folder: Path) -> dict:
    """What made the run folder `folder`: its meta.json where one was written by hand, else
    what its sweep's runs.json says of every start (`records.record_invocation`): the last
    command, the commits, the dates from first start to last end, the CPUs, the minutes."""
    if (folder / "meta.json").is_file():
        meta = _json(folder / "meta.json")
    elif (folder / RUNS).is_file():
        entries = _json(folder / RUNS)
        if not isinstance(entries, list) or not entries:
            raise MixiocError(f"{folder / RUNS} records no run")

        def each(name):
            return list(dict.fromkeys(str(e.get(name) or "?") for e in entries))

        def cpu(entry):
            extensions = entry.get("cpu_vector_extensions")
            return str(entry.get("cpu") or "?") + (
                f" ({', '.join(extensions)})" if extensions else "")

        changed = any(e.get("uncommitted_library_changes") for e in entries)
        meta = {"command": entries[-1].get("command"),
                "commit": ", ".join(each("commit")) + (" with uncommitted library changes"
                                                       if changed else ""),
                "date": f"{entries[0].get('started', '?')} to {entries[-1].get('finished', '?')}",
                "cpu": " and ".join(dict.fromkeys(cpu(e) for e in entries)),
                "wall_minutes": {
                    "pools": round(sum(e.get("prepare_seconds", 0) for e in entries) / 60, 1),
                    "sweep": round(sum(e.get("sweep_seconds", 0) for e in entries) / 60, 1)}}
        if len(entries) > 1:
            meta["note"] = f"made in {len(entries)} starts, each resuming the last"
    else:
        raise MixiocError(f"{folder} is not a run folder: it records no run (neither "
                          f"meta.json nor {RUNS})")
    if not meta.get("command"):
        raise MixiocError(f"{folder}: its record names no command")
    return meta


def read_run(folder: Path, config_of: ConfigOf) -> Run:
    """The run folder `folder` (the module doc), its summary recomputed from its rows."""
    missing = [name for name in RUN_FILES if not (folder / name).is_file()]
    if missing:
        raise MixiocError(f"{folder} is not a run folder: it lacks {', '.join(missing)}")
    try:
        return _read_run(folder, config_of)
    except (KeyError, ValueError, TypeError, AttributeError, IndexError) as error:
        raise MixiocError(f"{folder} holds a malformed record or table "
                          f"({type(error).__name__}: {error})") from None


class Runs:
    """Run folders, each read once (`read_run`) however many pages, profiles and documents
    cite it: by its name under `data` (`runs("PAGE/RUN")`) or by its folder (`runs.at`)."""

    def __init__(self, data: Path, config_of: ConfigOf):
        self.data, self.config_of, self._read = Path(data), config_of, {}

    def __call__(self, name: str) -> Run:
        folder = self.data / name
        if not folder.is_dir():
            raise MixiocError(f"{folder} does not exist (a spec names run {name!r})")
        return self.at(folder)

    def at(self, folder: Path) -> Run:
        key = Path(folder).resolve()
        if key not in self._read:
            self._read[key] = read_run(Path(folder), self.config_of)
        return self._read[key]


def _read_run(folder: Path, config_of: ConfigOf) -> Run:
    meta = run_record(folder)
    config = config_of(meta["command"])
    current = config.digest() == _json(folder / "sweep.json").get("digest")
    rows = _csv(folder / outputs(config.task)["returns"])
    if not rows:
        raise MixiocError(f"{folder} holds no result rows "
                          f"({outputs(config.task)['returns']} is missing or empty)")
    summary = summarise(rows, _json(folder / "references.json"), config,
                        _csv(folder / "dynamics.csv"))
    recorded = _json(folder / "summary.json")
    if "control_rms" in recorded:
        summary["control_rms"] = recorded["control_rms"]
    return Run(rows, summary, config, meta, current)


def robust_tables(run: Run) -> str:
    """Markdown: the interquartile mean of the normalised score per method and N with its
    95% bootstrap interval over seeds, and each comparison's probability of improvement
    (its method over its baseline, every pair of seeds, ties half) with its interval."""
    rows, summary, config = run.rows, run.summary, run.config
    axis = config.axis
    ns = sorted({p["n_pairs"] for line in summary["lines"] for p in line["points"]})
    header = ["| | " + " | ".join(f"{axis}={n}" for n in ns) + " |",
              "|" + "---|" * (len(ns) + 1)]
    text = ["Interquartile mean of the normalised score (the middle half of the seeds) "
            "[95% bootstrap interval over seeds]:", "", *header]
    for line in summary["lines"]:
        by_n = scores_of(rows, line["method"])
        cells = []
        for n in ns:
            values = list(by_n.get((round(line["suboptimal_fraction"], 2), n), {}).values())
            cells.append(f"{float(interquartile_mean(values)):.2f} "
                         f"{interval_text(iqm_ci(values))}"
                         if values else "")
        text.append(f"| {line['label']} | " + " | ".join(cells) + " |")
    comparisons = [(m, b) for m, b in config.comparisons
                   if m != b and m in config.methods and b in config.methods]
    if comparisons and len(config.suboptimal_fractions) == 1:
        text += ["", "Probability of improvement, P(the first method's score > the second's) "
                 "over every pair of seeds, ties counted half [95% bootstrap interval, seeds "
                 "resampled in pairs]; 0.5 is a tie:", "", *header]
        for method, baseline in comparisons:
            ours, theirs = scores_of(rows, method), scores_of(rows, baseline)
            cells = []
            for n in ns:
                a = ours.get((round(config.fractions(method)[0], 2), n), {})
                b = theirs.get((round(config.fractions(baseline)[0], 2), n), {})
                seeds = sorted(set(a) & set(b))
                x, y = [a[s] for s in seeds], [b[s] for s in seeds]
                cells.append(f"{float(probability_of_improvement(x, y)):.2f} "
                             f"{interval_text(improvement_ci(x, y))}" if seeds else "")
            text.append(f"| {get_method(method).label} over {get_method(baseline).label} | "
                        + " | ".join(cells) + " |")
    if summary["paired"]:
        text += ["", f"Verdicts of the paired differences: ahead or behind where the 95% "
                 f"interval is clear of zero (by less than {LEVEL} where it lies within "
                 f"±{LEVEL}), else level where it lies within ±{LEVEL}, else none:",
                 "", *header]
        for line in summary["paired"]:
            by_n = {p["n_pairs"]: p for p in line["points"]}
            text.append(f"| {line['label']} | " + " | ".join(
                verdict(by_n[n]) if n in by_n else "" for n in ns) + " |")
    if any(p["seeds"] < MIN_SEEDS for line in summary["lines"] for p in line["points"]):
        text += ["", f"A cell of fewer than {MIN_SEEDS} seeds has no interval and carries no "
                 "verdict."]
    return "\n".join(text) + "\n"


def verdict(point: dict) -> str:
    """A paired difference's verdict from its 95% interval: 'ahead' or 'behind' where it is
    clear of zero ('..., by less than LEVEL' where it lies within +-`LEVEL` too), else
    'level' where it lies within +-`LEVEL`, else 'none'; 'too few seeds' where there is no
    interval."""
    low, high = point["ci"]
    if not (low == low and high == high):  # NaN: fewer than MIN_SEEDS seeds
        return "too few seeds"
    small = -LEVEL <= low and high <= LEVEL
    if low > 0 or high < 0:
        side = "ahead" if low > 0 else "behind"
        return f"{side}, by less than {LEVEL}" if small else side
    return "level" if small else "none"


def _record(run: Run) -> str:
    meta, config = run.meta, run.config
    wall = ", ".join(f"{name} {minutes} min" for name, minutes in
                     meta.get("wall_minutes", {}).items())
    facts = [f"commit {meta.get('commit', '?')}", meta.get("date", "date not recorded"),
             meta.get("cpu", "CPU not recorded")] + ([wall] if wall else [])
    text = [f"`{meta['command']}`", "", f"Run at {'; '.join(facts)}; {len(config.seeds)} "
            f"seeds, {config.episodes} test episodes per fit."]
    if meta.get("note"):
        text[-1] += f" {meta['note'][0].upper()}{meta['note'][1:]}."
    if not run.current:
        text += ["", "**Stale:** this command on the current code gives other settings than "
                 "the run's (another sweep digest). The tables below are the run's rows, "
                 "summarised as the current code's settings for this command would have them "
                 "(its methods, comparisons and counts may differ from the run's own, in "
                 "sweep.json); the run should be made again."]
    return "\n".join(text) + "\n"


def run_block(folder: Path, config_of: ConfigOf, figures: Path | None,
              figure_link: str, runs: Runs | None = None) -> str:
    """The markdown standing for one run folder (the module doc); its figures drawn into
    `figures` (None: not drawn) and linked as `figure_link`/NAME."""
    run = (runs or Runs(folder.parent, config_of)).at(folder)
    summary, config = run.summary, run.config
    names = outputs(config.task)
    shown = ([names["returns_figure"]] + ([names["paired_figure"]] if summary["paired"] else [])
             + ([names["dynamics_figure"]] if summary["dynamics"] else []))
    if figures is not None:
        from mixioc.experiments.plots import (  # matplotlib here only
            plot_dynamics_error,
            plot_paired,
            plot_returns,
        )

        figures.mkdir(parents=True, exist_ok=True)
        plot_returns(summary, figures / names["returns_figure"], config.panels)
        if summary["paired"]:
            plot_paired(summary, figures / names["paired_figure"])
        if summary["dynamics"]:
            plot_dynamics_error(summary, figures / names["dynamics_figure"])
    links = "\n".join(f"![{name}]({figure_link}/{name})" for name in shown)
    return "\n".join([_record(run), links, "", markdown_table(summary).rstrip("\n"), "",
                      robust_tables(run).rstrip("\n")]) + "\n"


def profile_block(data: Path, n: int, names: list[str], config_of: ConfigOf,
                  figures: Path | None, figure_link: str, runs: Runs | None = None) -> str:
    """Markdown for several runs of one page at one N: per method, its scores over every
    run's seeds pooled, the interquartile mean with rliable's stratified bootstrap interval
    (each run's seeds resampled within the run), the fraction of runs above
    `FAILING_SCORE`, and the performance profile (the fraction above each tau) drawn into
    `figures` (None: not drawn) as profile-N.png."""
    scores: dict = {}
    runs = runs or Runs(data, config_of)
    for name in names:
        run = runs.at(data / name)
        for method in run.config.methods:
            by_key = {key: v for key, v in scores_of(run.rows, method).items() if key[1] == n}
            if not by_key:
                raise MixiocError(f"{data / name} has no {method} cell at N = {n}")
            for (share, _), by_seed in sorted(by_key.items()):
                label = (get_method(method).label if len(by_key) == 1
                         else get_method(method).display(share))
                scores.setdefault(label, []).append(list(by_seed.values()))
    axis = run.config.axis
    text = [f"At {axis} = {n}, each method's scores over the runs' seeds "
            f"pooled ({', '.join(names)}): the interquartile mean with its 95% stratified "
            "bootstrap interval (each run's seeds resampled within the run), and the share "
            f"of runs at or above {FAILING_SCORE} of the expert:", "",
            "| method | runs x seeds | IQM [95% interval] | share at or above "
            f"{FAILING_SCORE} |", "|---|---|---|---|"]
    for label, per_run in scores.items():
        pooled = [s for values in per_run for s in values]
        low, high = stratified_iqm_ci(per_run)
        text.append(f"| {label} | {len(per_run)} x {len(per_run[0])} | "
                    f"{float(interquartile_mean(pooled)):.2f} {interval_text((low, high))} | "
                    f"{sum(s >= FAILING_SCORE for s in pooled) / len(pooled):.2f} |")
    figure = f"profile-{n}.png"
    if figures is not None:
        from mixioc.experiments.plots import plot_profile  # matplotlib here only

        figures.mkdir(parents=True, exist_ok=True)
        curves = {label: performance_profile([s for v in per_run for s in v], THRESHOLDS)
                  for label, per_run in scores.items()}
        plot_profile(curves, THRESHOLDS, figures / figure,
                     f"Performance profiles at {axis} = {n}, {len(names)} runs")
    return "\n".join([f"![{figure}]({figure_link}/{figure})", "", *text]) + "\n"


def render_page(data: Path, config_of: ConfigOf, figures: Path | None = None,
                figure_link: str = FIGURE_LINK, shown_as: str | None = None,
                runs: Runs | None = None) -> str:
    """The page of the data folder `data`: its template with every run marker replaced (the
    header names the folder as `shown_as`, default its place under `DATA`); the figures of
    its run NAME drawn into `figures`/PAGE/NAME (None: not drawn) and linked from the page as
    `figure_link`/PAGE/NAME/FILE."""
    template = data / TEMPLATE
    if not template.is_file():
        raise MixiocError(f"{data} has no {TEMPLATE} (the page's template)")
    text = template.read_text()
    if not RUN_MARKER.search(text):
        raise MixiocError(f"{template} names no run (a line '<!-- run NAME -->')")
    source = shown_as or (DATA / data.name).as_posix()
    header = (f"<!-- Generated by `mixioc report` from {source}/; edit {source}/{TEMPLATE} "
              "instead, then run `mixioc report`. -->\n\n")
    runs = runs or Runs(data, config_of)

    def block(match):
        # Each run's figures in a folder of their own: two runs of one task (a rerun, a
        # searched sweep) draw figures of the same names.
        where = f"{data.name}/{match['name']}"
        return run_block(data / match["name"], config_of,
                         None if figures is None else figures / where,
                         f"{figure_link}/{where}", runs).rstrip("\n")

    def profile(match):
        where = f"{data.name}/profiles"
        return profile_block(data, int(match["n"]), match["runs"].split(), config_of,
                             None if figures is None else figures / where,
                             f"{figure_link}/{where}", runs).rstrip("\n")

    return header + PROFILE_MARKER.sub(profile, RUN_MARKER.sub(block, text))


def build_pages(data: Path, pages: Path, config_of: ConfigOf, figures: Path | None = None,
                check: bool = False, runs: Runs | None = None) -> list[Path]:
    """Every page of `data` (each sub-folder with a template) written to `pages`/NAME.md, or
    with `check` only compared with what is there; returns the pages written, or those that
    differ from what would be generated. `runs`: the folders read so far (to share them with
    the documents `mixioc report` fills next)."""
    runs = runs or Runs(data, config_of)
    folders = sorted(p for p in Path(data).iterdir() if (p / TEMPLATE).is_file())
    if not folders:
        raise MixiocError(f"{data} holds no page (no sub-folder with a {TEMPLATE})")
    changed = []
    for folder in folders:
        page = Path(pages) / f"{folder.name}.md"
        text = render_page(folder, config_of, None if check else figures, runs=runs)
        if check:
            if not page.is_file() or page.read_text() != text:
                changed.append(page)
        else:
            atomic_write_text(page, text)
            changed.append(page)
    return changed
