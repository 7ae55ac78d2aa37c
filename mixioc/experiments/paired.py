"""Paired comparisons over seeds: what a verdict rests on.

At one seed every method and mix of a sweep fits the same drawn pairs (the tasks' draws use
common random numbers, see `Task.demonstrations`), and every fit is evaluated on the same
test episodes; so the difference of two methods' scores at one seed is a paired sample, and
the mean of those differences over seeds, with a bootstrap interval, says which method is
ahead and how surely. A seed "fails" when its fit's normalised score is below
`FAILING_SCORE`: its average return is nearer the random policy's than the expert's.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.stats

from mixioc.core.errors import MixiocError
from mixioc.core.methods import get_method

FAILING_SCORE = 0.5
"""A fit whose normalised score (return - random) / (expert - random) is below this fails."""
MIN_SEEDS = 5
"""Fewer values than this get no bootstrap interval: with two to four the resamples take a
handful of distinct means, and the interval says more about the resampler than the data."""


def bootstrap_ci(values, confidence: float = 0.95, resamples: int = 9999
                 ) -> tuple[float, float]:
    """A bias-corrected and accelerated (BCa) bootstrap interval of the mean by
    `scipy.stats.bootstrap`, seeded, falling back to the percentile interval where BCa is
    undefined; NaN for fewer than `MIN_SEEDS` values, the value itself when they all agree."""
    values = np.asarray(values, np.float64)
    if len(values) < MIN_SEEDS:
        return float("nan"), float("nan")
    if np.all(values == values[0]):
        return float(values[0]), float(values[0])
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", scipy.stats.DegenerateDataWarning)
            warnings.simplefilter("ignore", RuntimeWarning)
            interval = scipy.stats.bootstrap(
                (values,), np.mean, confidence_level=confidence, n_resamples=resamples,
                method=method, rng=np.random.default_rng(0)).confidence_interval
        if np.isfinite(interval.low) and np.isfinite(interval.high):
            break
    return float(interval.low), float(interval.high)


def interquartile_mean(values, axis: int = -1):
    """The mean of the middle half of `values` along `axis` (rliable's IQM: a quarter
    trimmed off each end)."""
    return scipy.stats.trim_mean(np.asarray(values, np.float64), 0.25, axis=axis)


def _bootstrapped(statistic, samples, confidence: float, resamples: int, paired: bool
                  ) -> tuple[float, float]:
    """A seeded percentile bootstrap interval of `statistic` over `samples` (arrays over
    seeds, resampled together where `paired`); NaN for fewer than `MIN_SEEDS` seeds."""
    if len(samples[0]) < MIN_SEEDS:
        return float("nan"), float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.stats.DegenerateDataWarning)
        interval = scipy.stats.bootstrap(
            samples, statistic, paired=paired, vectorized=True, method="percentile",
            confidence_level=confidence, n_resamples=resamples,
            rng=np.random.default_rng(0)).confidence_interval
    return float(interval.low), float(interval.high)


def iqm_ci(values, confidence: float = 0.95, resamples: int = 2000) -> tuple[float, float]:
    """The interquartile mean's percentile bootstrap interval over seeds (with one task,
    rliable's stratified bootstrap is this one)."""
    values = np.asarray(values, np.float64)
    if len(values) < MIN_SEEDS:
        return float("nan"), float("nan")
    if np.all(values == values[0]):
        return float(values[0]), float(values[0])
    return _bootstrapped(interquartile_mean, (values,), confidence, resamples, paired=False)


def stratified_iqm_ci(tasks: list, confidence: float = 0.95, resamples: int = 2000
                      ) -> tuple[float, float]:
    """The interquartile mean over several tasks' scores pooled, with rliable's stratified
    percentile bootstrap interval: each task's seeds resampled within that task. `tasks`:
    one array of seed scores per task. NaN where a task has fewer than `MIN_SEEDS` seeds."""
    tasks = [np.asarray(values, np.float64) for values in tasks]
    if not tasks or min(len(values) for values in tasks) < MIN_SEEDS:
        return float("nan"), float("nan")
    rng = np.random.default_rng(0)
    draws = np.concatenate([values[rng.integers(0, len(values), (resamples, len(values)))]
                            for values in tasks], axis=1)
    statistics = interquartile_mean(draws, axis=1)
    tail = (1 - confidence) / 2
    return (float(np.quantile(statistics, tail)), float(np.quantile(statistics, 1 - tail)))


def performance_profile(scores, thresholds) -> np.ndarray:
    """The fraction of `scores` (every task's seeds pooled) above each threshold tau
    (rliable's score distribution, the run-score performance profile)."""
    scores = np.asarray(scores, np.float64)
    return np.mean(scores[None, :] > np.asarray(thresholds, np.float64)[:, None], axis=1)


def probability_of_improvement(ours, theirs, axis: int = -1):
    """P(X > Y) + P(X = Y) / 2 for X one of `ours` and Y one of `theirs` (along `axis`), over
    every pair of runs (rliable's probability of improvement, the Mann-Whitney U statistic
    over len(ours) len(theirs))."""
    x = np.moveaxis(np.asarray(ours, np.float64), axis, -1)[..., :, None]
    y = np.moveaxis(np.asarray(theirs, np.float64), axis, -1)[..., None, :]
    return np.mean((x > y) + 0.5 * (x == y), axis=(-2, -1))


def improvement_ci(ours, theirs, confidence: float = 0.95, resamples: int = 2000
                   ) -> tuple[float, float]:
    """`probability_of_improvement`'s percentile bootstrap interval, the seeds of both sides
    resampled together (the design is paired by seed)."""
    ours, theirs = np.asarray(ours, np.float64), np.asarray(theirs, np.float64)
    if len(ours) < MIN_SEEDS:
        return float("nan"), float("nan")
    if np.all(ours == ours[0]) and np.all(theirs == theirs[0]):
        value = float(probability_of_improvement(ours, theirs))
        return value, value
    return _bootstrapped(probability_of_improvement, (ours, theirs), confidence, resamples,
                         paired=True)


def interval_text(interval, signed: bool = False, digits: int = 2) -> str:
    """'[low, high]' to `digits` decimals, or '[< MIN_SEEDS seeds]' where there is none."""
    low, high = interval
    if not (np.isfinite(low) and np.isfinite(high)):
        return f"[< {MIN_SEEDS} seeds]"
    form = f"{'+' if signed else ''}.{digits}f"
    return f"[{low:{form}}, {high:{form}}]"


def failing(scores, threshold: float = FAILING_SCORE) -> int:
    """How many of the normalised `scores` fail (lie below `threshold`)."""
    return int(np.sum(np.asarray(scores, np.float64) < threshold))


def scores_of(rows, method: str) -> dict:
    """{(share, N): {seed: normalised score}} of one method's rows."""
    out: dict = {}
    for row in rows:
        if row["method"] == method:
            key = (round(float(row["suboptimal_fraction"]), 2), int(row["n_pairs"]))
            out.setdefault(key, {})[int(row["seed"])] = float(row["normalized_score"])
    return out


def paired_differences(rows, method: str, baseline: str, baseline_rows=None,
                       labels: tuple[str, str] | None = None, share: float | None = None,
                       baseline_share: float | None = None) -> list[dict]:
    """Per mix of `method` and N, the paired difference of normalised scores, `method` minus
    `baseline`, over the seeds both were run at.

    Within one sweep (`baseline_rows` None) each mix of `method` is paired with the baseline's
    own single mix (IOCfOD and BC fit the N optimal pairs of the draw, share 0). Across two
    sweeps of one task (`baseline_rows` another sweep's rows, e.g. an ablation's) a mix is
    paired with the same mix. `share` keeps one mix of `method` only; `baseline_share` pairs
    every mix with that mix of the baseline (so one mix can be set against another). Each
    point: the seeds, the mean difference and its 95% bootstrap interval, the seeds where
    `method` is ahead and behind, and how many seeds of each fail (`FAILING_SCORE`).
    """
    ours = scores_of(rows, method)
    if share is not None:
        ours = {key: v for key, v in ours.items() if key[0] == round(float(share), 2)}
    across = baseline_rows is not None
    theirs = scores_of(baseline_rows if across else rows, baseline)
    if not ours or not theirs:
        return []
    fixed = None if baseline_share is None else round(float(baseline_share), 2)
    if fixed is None and not across:
        shares = {s for s, _ in theirs}
        if len(shares) != 1:
            raise MixiocError(f"{baseline} was run at several mixes {sorted(shares)}; name the "
                              "one to pair with")
        (fixed,) = shares
    names = labels or (None, None)

    def label(ours_share, base_share):
        return (f"{names[0] or get_method(method).display(ours_share)} − "
                f"{names[1] or get_method(baseline).display(base_share)}")

    lines = _pair(ours, theirs, fixed, label, scores=True)
    for line in lines:
        line.update(method=method, baseline=baseline)
    return lines


def paired_dynamics(dynamics_rows, test: str = "optimal") -> list[dict]:
    """The dynamics' next-state error on held-out `test` pairs ('optimal' or 'suboptimal'),
    each sub-optimal share of the training pairs minus share 0 (the N optimal pairs of the
    same draw), per N, paired by seed: below zero the mix predicts better."""
    errors: dict = {}
    for row in dynamics_rows:
        key = (round(float(row["suboptimal_fraction"]), 2), int(row["n_pairs"]))
        errors.setdefault(key, {})[int(row["seed"])] = float(row[f"error_{test}"])
    mixed = {key: v for key, v in errors.items() if key[0] > 0}
    lines = _pair(mixed, errors, 0.0,
                  lambda share, _: f"{share:.0%} − 0% sub-optimal, {test} test pairs",
                  scores=False)
    for line in lines:
        line.update(method="dynamics", baseline="dynamics", test=test)
    return lines


def _pair(ours: dict, theirs: dict, fixed: float | None, label, scores: bool) -> list[dict]:
    """Pair {(share, N): {seed: value}} tables seed by seed: each share of `ours` against
    `theirs` at the share `fixed` (None: the same share)."""
    lines: dict = {}
    for (share, n), by_seed in sorted(ours.items()):
        base_share = share if fixed is None else fixed
        other = theirs.get((base_share, n))
        if other is None:
            continue
        seeds = sorted(set(by_seed) & set(other))
        if not seeds:
            continue
        a = np.array([by_seed[s] for s in seeds])
        b = np.array([other[s] for s in seeds])
        difference = a - b
        low, high = bootstrap_ci(difference)
        point = {"n_pairs": n, "seeds": len(seeds), "mean": float(difference.mean()),
                 "ci": [low, high], "ahead": int(np.sum(difference > 0)),
                 "behind": int(np.sum(difference < 0))}
        if scores:
            point.update(failing=failing(a), baseline_failing=failing(b))
        if share not in lines:
            lines[share] = {"suboptimal_fraction": share, "label": label(share, base_share),
                            "points": []}
        lines[share]["points"].append(point)
    return list(lines.values())


def paired_table(lines: list[dict], what: str | None = None, digits: int = 2,
                 axis: str = "N") -> str:
    """Markdown: rows the comparisons, columns N (or what `axis` names), cells 'mean
    difference [95% interval] above/below zero of seeds', then (for scores) the failing seeds
    of both sides; `what` replaces the heading's 'normalised score'; `digits` decimals."""
    if not lines:
        return ""
    ns = sorted({p["n_pairs"] for line in lines for p in line["points"]})
    header = ["| comparison | " + " | ".join(f"{axis}={n}" for n in ns) + " |",
              "|" + "---|" * (len(ns) + 1)]

    def rows(cell) -> list[str]:
        out = []
        for line in lines:
            by_n = {p["n_pairs"]: p for p in line["points"]}
            out.append(f"| {line['label']} | "
                       + " | ".join(cell(by_n[n]) if n in by_n else "" for n in ns) + " |")
        return out

    subject = what or ("the normalised score over seeds (same pairs, same test episodes): "
                       "mean [95% bootstrap interval] and seeds ahead/behind")
    text = [f"Paired differences of {subject}:", "", *header]
    text += rows(lambda p: f"{p['mean']:+.{digits}f} "
                           f"{interval_text(p['ci'], signed=True, digits=digits)} "
                           f"{p['ahead']}/{p['behind']}")
    if "failing" not in lines[0]["points"][0]:
        return "\n".join(text) + "\n"
    text += ["", f"Failing seeds (normalised score below {FAILING_SCORE}), first side / "
             "second side, of the seeds paired:", "", *header]
    text += rows(lambda p: f"{p['failing']} / {p['baseline_failing']} of {p['seeds']}")
    return "\n".join(text) + "\n"
