"""Claims and headline tables, written into hand-written documents from the committed runs.

One concept: a region of a document (README.md, docs/claims.md, docs/performance.md) that
`mixioc report` rebuilds. The document's own text stays as written; between the lines

    <!-- generated NAME -->
    <!-- end generated NAME -->

`fill_document` puts what the spec `DATA/NAME.json` gives, computed from the run folders
under `DATA` (`pages.Runs`, `pages.read_run`: every number recomputed from the per-seed
rows):

* a **claims** spec (`"kind": "claims"`) lists claims, each with what it expects of a paired
  difference ("ahead", "behind", "level", "not behind": the interval's lower end above
  -`LEVEL`, or "not ahead": its upper end below `LEVEL`) and its evidence: cells of
  committed runs, each a method (at a share) against a baseline (at a share, in the same
  run or another: `baseline_run`), or a dynamics error against the optimal pairs', at some
  N. Each claim gets one verdict word (`claim_verdict`): *holds*, *holds with a
  qualification* (its own, or that it holds at most cells but not all), *does not
  reproduce* (it holds at half of the cells or fewer), *not robust* (two runs of the same
  comparison disagree: a rerun, another CPU), or *no verdict* (fewer than `VERDICT_SEEDS`
  seeds). A claim's own qualification qualifies a claim that holds; the page shows it
  whatever the verdict;
* a **headline** spec (`"kind": "headline"`) lists rows, each a run and an N, and the methods
  as columns: each cell the mean normalised score over seeds with its 95% interval;
* a **costs** spec (`"kind": "costs"`) lists every committed run with its command, seeds,
  CPU, dates and wall minutes, and their total.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_text
from mixioc.core.methods import get_method
from mixioc.experiments.pages import LEVEL, TEMPLATE, ConfigOf, Run, Runs
from mixioc.experiments.paired import interval_text, paired_differences

VERDICT_SEEDS = 10
"""A cell of fewer seeds carries no verdict (issue 33: a 5-seed cell is marked as such)."""

EXPECTATIONS = ("ahead", "behind", "level", "not behind", "not ahead")

REGION = re.compile(r"(?P<open><!-- generated (?P<name>[A-Za-z0-9_-]+) -->\n)(?P<body>.*?)"
                    r"(?P<close><!-- end generated (?P=name) -->)", re.DOTALL)
"""A generated region of a document; its body is rebuilt, its two marker lines kept."""

DOCUMENTS = (Path("README.md"), Path("docs/claims.md"), Path("docs/performance.md"))
"""The documents with generated regions (`mixioc report`'s default), from the repository
root."""


@dataclasses.dataclass(frozen=True)
class Cell:
    """One paired difference a claim rests on: a run, a comparison, an N."""

    run: str
    protocol: str
    """The run's task and protocol in words (its title and label): cells of two runs with
    the same protocol and comparison are reruns of each other."""
    comparison: str
    n: int
    seeds: int
    mean: float
    ci: tuple[float, float]

    def meets(self, expect: str) -> bool:
        low, high = self.ci
        return {"ahead": low > 0, "behind": high < 0,
                "level": -LEVEL <= low and high <= LEVEL,
                "not behind": low >= -LEVEL, "not ahead": high <= LEVEL}[expect]


def _number(entry: dict, key: str, where: str):
    value = entry.get(key)
    if value is not None and not isinstance(value, (int, float)):
        raise MixiocError(f"{where}: {key} must be a number, not {value!r}")
    return value


def evidence_cells(entry: dict, runs: Runs, where: str) -> list[Cell]:
    """The cells of one evidence entry: `method` (at `share`) minus `baseline` (at
    `baseline_share`, in `baseline_run` or the same run) at each N of `n`; or, for an entry
    naming `dynamics` ('optimal' or 'suboptimal': the held-out pairs), the dynamic network's
    next-state error trained on the mix `share` minus trained on the optimal pairs alone
    (below zero: the sub-optimal pairs made it predict better)."""
    if "dynamics" in entry:
        return _dynamics_cells(entry, runs, where)
    for key in ("run", "method", "baseline", "n"):
        if key not in entry:
            raise MixiocError(f"{where}: an evidence entry needs {key!r}")
    run = runs(entry["run"])
    base = runs(entry["baseline_run"]) if entry.get("baseline_run") else None
    share, base_share = _number(entry, "share", where), _number(entry, "baseline_share", where)
    lines = paired_differences(run.rows, entry["method"], entry["baseline"],
                               None if base is None else base.rows, share=share,
                               baseline_share=base_share)
    if share is None and len(lines) > 1:
        raise MixiocError(f"{where}: {entry['method']} was run at several shares in "
                          f"{entry['run']}; name the share")
    if not lines:
        raise MixiocError(f"{where}: {entry['run']} holds no pair of {entry['method']} "
                          f"and {entry['baseline']} at those shares")
    (line,) = lines
    by_n = {p["n_pairs"]: p for p in line["points"]}
    cells = []
    for n in entry["n"]:
        if n not in by_n:
            raise MixiocError(f"{where}: {entry['run']} has no paired cell at N = {n} "
                              f"(it has {sorted(by_n)})")
        p = by_n[n]
        label = line["label"] + (f" ({entry['baseline_run']})" if base is not None else "")
        cells.append(Cell(entry["run"], _protocol(run), label, n, p["seeds"],
                          p["mean"], tuple(p["ci"])))
    return cells


def _protocol(run: Run) -> str:
    return f"{run.config.task.title} {run.config.label}".strip()


def _dynamics_cells(entry: dict, runs: Runs, where: str) -> list[Cell]:
    for key in ("run", "share", "n"):
        if key not in entry:
            raise MixiocError(f"{where}: a dynamics evidence entry needs {key!r}")
    run = runs(entry["run"])
    share = _number(entry, "share", where)
    lines = [line for line in run.summary["paired_dynamics"]
             if line["test"] == entry["dynamics"]
             and round(line["suboptimal_fraction"], 2) == round(share, 2)]
    if not lines:
        raise MixiocError(f"{where}: {entry['run']} holds no dynamics error of the "
                          f"{share:.0%} mix on {entry['dynamics']} pairs")
    by_n = {p["n_pairs"]: p for p in lines[0]["points"]}
    missing = [n for n in entry["n"] if n not in by_n]
    if missing:
        raise MixiocError(f"{where}: {entry['run']} has no paired cell at N = {missing[0]} "
                          f"(it has {sorted(by_n)})")
    return [Cell(entry["run"], _protocol(run), "dynamics error: " + lines[0]["label"],
                 n, by_n[n]["seeds"], by_n[n]["mean"], tuple(by_n[n]["ci"]))
            for n in entry["n"]]


def _comparison_key(entry: dict, cells: list[Cell]) -> tuple:
    """What makes two evidence entries runs of one comparison: the protocol and the cells."""
    return (cells[0].protocol,) + tuple(entry.get(k) for k in ("method", "share", "baseline",
                                                          "baseline_share", "dynamics")
                                    ) + (tuple(entry["n"]),)


def claim_verdict(claim: dict, cells_by_entry: list[list[Cell]]) -> str:
    """The claim's verdict word (the module doc). Evidence entries with the same comparison
    at the same N under the same protocol (`Cell.protocol`) in different runs are reruns of
    each other (the same command again, or on another CPU, or on searched settings): where
    one meets the claim at a cell and another does not, the claim is not robust."""
    expect = claim["expect"]
    counted = [(entry, cells)
               for entry, cells in zip(claim["evidence"], cells_by_entry, strict=True)
               if all(c.seeds >= VERDICT_SEEDS for c in cells)]
    if not counted:
        return f"no verdict (fewer than {VERDICT_SEEDS} seeds)"
    by_comparison: dict = {}
    for entry, cells in counted:
        by_comparison.setdefault(_comparison_key(entry, cells), []).append(
            tuple(c.meets(expect) for c in cells))
    if any(len(set(patterns)) > 1 for patterns in by_comparison.values()):
        return "not robust"
    met = [c.meets(expect) for _, cells in counted for c in cells]
    where = f"at {sum(met)} of its {len(met)} cells"
    if 2 * sum(met) <= len(met):
        return "does not reproduce" + (f" (it holds {where} only, the table's last column)"
                                       if any(met) else "")
    qualifications = ([f"{where}, the table's last column"] if not all(met) else []) + (
        [claim["qualification"]] if claim.get("qualification") else [])
    if qualifications:
        return "holds with a qualification: " + "; ".join(qualifications)
    return "holds"


def _claims(spec: dict, runs: Runs, where: str) -> str:
    claims = spec.get("claims")
    if not isinstance(claims, list) or not claims:
        raise MixiocError(f"{where}: a claims spec needs a non-empty list 'claims'")
    text, records, glance = [], {}, []
    for number, claim in enumerate(claims, 1):
        at = f"{where}, claim {number}"
        if claim.get("expect") not in EXPECTATIONS:
            raise MixiocError(f"{at}: expect must be one of {', '.join(EXPECTATIONS)}, "
                              f"not {claim.get('expect')!r}")
        if not claim.get("claim") or not claim.get("evidence"):
            raise MixiocError(f"{at}: a claim needs its text ('claim') and 'evidence'")
        cells = [evidence_cells(entry, runs, at) for entry in claim["evidence"]]
        by = {"paper": "the paper's claim", "mixioc": "our claim"}.get(claim.get("by"), "")
        word = claim_verdict(claim, cells)
        glance.append(f"| {number} | {claim['claim']} | "
                      f"{ {'paper': 'paper', 'mixioc': 'ours'}.get(claim.get('by'), '')} | "
                      f"{word.split(' (')[0].split(':')[0]} |")
        text += [f"### {number}. {claim['claim']}", "",
                 f"{by.capitalize() + '; ' if by else ''}expected: {claim['expect']}. "
                 f"**Verdict: {word}.**", "",
                 "| run | paired difference | N | seeds | mean [95% interval] | holds here |",
                 "|---|---|---|---|---|---|"]
        for cell in (c for group in cells for c in group):
            here = ("yes" if cell.meets(claim["expect"]) else "no"
                    ) if cell.seeds >= VERDICT_SEEDS else "no verdict"
            text.append(f"| {cell.run} | {cell.comparison} | {cell.n} | {cell.seeds} "
                        f"| {cell.mean:+.3f} {interval_text(cell.ci, signed=True, digits=3)} "
                        f"| {here} |")
            records[cell.run] = runs(cell.run).meta
        if claim.get("qualification") and not word.startswith("holds"):
            text += ["", f"Beside the verdict: {claim['qualification']}."]
        if claim.get("note"):
            text += ["", claim["note"]]
        text.append("")
    text = ["| | claim | by | verdict |", "|---|---|---|---|", *glance, ""] + text
    text += ["Runs:", ""]
    text += [f"- {name}: commit {meta.get('commit', '?')}; {meta.get('date', '?')}; "
             f"{meta.get('cpu', 'CPU not recorded')}" for name, meta in sorted(records.items())]
    return "\n".join(text) + "\n"


def _headline(spec: dict, runs: Runs, where: str) -> str:
    methods, rows = spec.get("methods"), spec.get("rows")
    if not isinstance(methods, list) or not methods or not isinstance(rows, list) or not rows:
        raise MixiocError(f"{where}: a headline spec needs lists 'methods' and 'rows'")
    text = ["| | " + " | ".join(get_method(m).label for m in methods) + " |",
            "|---|" + "---|" * len(methods)]
    for row in rows:
        run = runs(row["run"])
        shares = row.get("shares", {})
        cells = []
        for method in methods:
            found = [p for line in run.summary["lines"] if line["method"] == method
                     and (method not in shares
                          or round(line["suboptimal_fraction"], 2) == round(shares[method], 2))
                     for p in line["points"] if p["n_pairs"] == row["n"]]
            if len(found) > 1:
                raise MixiocError(f"{where}: {method} has several shares in {row['run']}; "
                                  "name one in the row's 'shares'")
            cells.append(f"{found[0]['normalized']:.2f} "
                         f"{interval_text(found[0]['normalized_ci'])}" if found else "")
        text.append(f"| {row['label']} | " + " | ".join(cells) + " |")
    seeds = sorted({len(runs(row["run"]).config.seeds) for row in rows})
    text += ["", f"Mean normalised score over {' or '.join(map(str, seeds))} seeds (expert 1, "
             "random policy 0) [95% bootstrap interval]."]
    return "\n".join(text) + "\n"


def _costs(spec: dict, runs: Runs, where: str) -> str:
    """Every run folder of every page: its command, CPU, dates and wall minutes, and the
    total (the compute that the committed results cost)."""
    names = sorted(f"{page.name}/{folder.name}" for page in runs.data.iterdir()
                   if (page / TEMPLATE).is_file()
                   for folder in page.iterdir() if (folder / "sweep.json").is_file())
    if not names:
        raise MixiocError(f"{where}: {runs.data} holds no run folder")
    text = ["| run | command | seeds | CPU | when | minutes |", "|---|---|---|---|---|---|"]
    total = 0.0
    for name in names:
        run = runs(name)
        minutes = sum(run.meta.get("wall_minutes", {}).values())
        total += minutes
        command = run.meta["command"].replace(".venv/bin/", "").replace("|", "\\|")
        text.append(f"| {name} | `{command}` | {len(run.config.seeds)} | "
                    f"{run.meta.get('cpu', '?')} | {run.meta.get('date', '?')} | "
                    f"{minutes:.1f} |")
    text += ["", f"{len(names)} run{'s' * (len(names) != 1)}, {total:.0f} minutes "
             f"({total / 60:.1f} hours) of wall time on the 2-core machine, each run alone on "
             "it unless its page says otherwise."]
    return "\n".join(text) + "\n"


KINDS = {"claims": _claims, "headline": _headline, "costs": _costs}


def render_region(name: str, data: Path, runs: Runs) -> str:
    """The body of the region NAME: what the spec `data`/NAME.json gives."""
    path = Path(data) / f"{name}.json"
    try:
        spec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise MixiocError(f"{path} is unreadable ({error})") from None
    if not isinstance(spec, dict) or spec.get("kind") not in KINDS:
        raise MixiocError(f"{path}: 'kind' must be one of {', '.join(KINDS)}")
    try:
        return KINDS[spec["kind"]](spec, runs, str(path))
    except (KeyError, TypeError) as error:
        raise MixiocError(f"{path} is malformed ({type(error).__name__}: {error})") from None


def fill_document(document: Path, data: Path, config_of: ConfigOf, check: bool = False,
                  runs: Runs | None = None) -> bool:
    """Rebuild every generated region of `document` from `data`; with `check` only compare.
    Returns whether the document is (or was) not what its data give."""
    text = Path(document).read_text()
    if not REGION.search(text):
        raise MixiocError(f"{document} has no generated region "
                          "('<!-- generated NAME -->' ... '<!-- end generated NAME -->')")
    runs = runs or Runs(data, config_of)
    filled = REGION.sub(lambda m: m["open"] + render_region(m["name"], data, runs)
                        + m["close"], text)
    if filled != text and not check:
        atomic_write_text(Path(document), filled)
    return filled != text
