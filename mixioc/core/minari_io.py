"""Minari datasets (the gymnasium ecosystem's offline format) in and out of `Demonstrations`.

Minari is an optional dependency (`pip install mixioc[minari]`), imported inside the functions.
Datasets are created and read locally under `$MINARI_DATASETS_PATH` (default
`~/.minari/datasets`); nothing is ever downloaded. The mapping is in docs/DATA_FORMAT.md.
"""

from __future__ import annotations

import contextlib
import numbers
import os
import shutil
import warnings

import numpy as np

from mixioc.core.data import FORMAT_NAME, FORMAT_VERSION, Demonstrations
from mixioc.core.errors import MixiocError

METADATA_KEY = "mixioc"
"""The dataset-level metadata entry `to_minari` writes: our format, `metadata`, and whether the
demonstrations had episode ids."""
LABEL_KEY = "optimal"
"""The quality label: per step in `infos`, and per episode in episode metadata when homogeneous."""
EPISODE_ID_KEY = "mixioc_episode_id"
DEMONSTRATED_KEY = "demonstrated_action"
"""infos key of the demonstrated (clean) control where it differs from the executed action."""
"""Episode metadata: the `Demonstrations.episode_ids` value of a Minari episode's pairs."""
QUALITY_RULES = ("episodes", "return_quantile")

# Warnings create_dataset_from_buffers gives for every field left None; an export without an
# environment cannot avoid them (eval_env, env_spec), and they say nothing about the data.
_NONE_FIELD_WARNINGS = (r"`\w+` is set to None", r"env_spec is None")


def _minari():
    try:
        import minari
    except ImportError:
        raise MixiocError("Minari support needs `pip install mixioc[minari]`") from None
    return minari


def _datasets_root() -> str:
    return os.environ.get("MINARI_DATASETS_PATH",
                          os.path.join(os.path.expanduser("~"), ".minari", "datasets"))


def _same_bits(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise: do `a` and `b` hold the same bits (so 0.0 and -0.0 differ)?"""
    words = np.dtype(f"u{a.dtype.itemsize}")
    return np.all(np.ascontiguousarray(a).view(words) == np.ascontiguousarray(b).view(words),
                  axis=1)


def _runs(demos: Demonstrations, observation_dtype) -> list[np.ndarray]:
    """Row indices of each Minari episode: maximal blocks of adjacent rows that form one
    trajectory (same episode id, and each pair's next state is the next row's state)."""
    states = demos.states.astype(observation_dtype)
    next_states = demos.next_states.astype(observation_dtype)
    chained = _same_bits(next_states[:-1], states[1:])
    if demos.episode_ids is not None:
        chained &= demos.episode_ids[:-1] == demos.episode_ids[1:]
    starts = np.flatnonzero(~chained) + 1
    return np.split(np.arange(demos.n), starts)


def _terminated_rows(demos: Demonstrations) -> set[int]:
    """The last row of each episode listed in `metadata["terminated_episodes"]`."""
    listed = demos.metadata.get("terminated_episodes", [])
    if not listed:
        return set()
    if demos.episode_ids is None:
        raise MixiocError("metadata['terminated_episodes'] names episodes, but the "
                          "demonstrations have no episode_ids")
    if not isinstance(listed, list | tuple) or not all(
            isinstance(e, numbers.Integral) and not isinstance(e, bool) for e in listed):
        raise MixiocError(f"metadata['terminated_episodes'] must be a list of episode ids, "
                          f"got {listed!r}")
    unknown = sorted(set(listed) - set(demos.episode_ids.tolist()))
    if unknown:
        raise MixiocError(f"metadata['terminated_episodes'] names episodes that are not in the "
                          f"demonstrations: {unknown}")
    rows = set()
    for episode in listed:
        rows.add(int(np.flatnonzero(demos.episode_ids == episode)[-1]))
    return rows


def _check_rewards(rewards, n: int) -> np.ndarray:
    if rewards is None:
        return np.zeros(n)
    try:
        rewards = np.asarray(rewards, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise MixiocError(f"rewards must be numbers, one per pair: {error}") from None
    if rewards.shape != (n,):
        raise MixiocError(f"rewards must have shape ({n},), one per pair, got {rewards.shape}")
    if not np.all(np.isfinite(rewards)):
        bad = int(np.flatnonzero(~np.isfinite(rewards))[0])
        raise MixiocError(f"rewards contain NaN or inf (first at pair {bad})")
    return rewards


def to_minari(demos: Demonstrations, dataset_id: str, rewards=None, *,
              description: str | None = None, author: str | None = None,
              author_email: str | None = None, code_permalink: str | None = None,
              data_format: str | None = None):
    """Write `demos` as a new local Minari dataset and return it (a `minari.MinariDataset`).

    Each Minari episode is a maximal block of adjacent rows that is one trajectory: the same
    episode id (when there are ids) and each pair's `next_states` bit for bit the next row's
    state. An episode sampled with gaps, or pairs without episode ids, thus become several
    (possibly one-step) Minari episodes; `from_minari` reads them back row for row.

    Args:
        demos: the demonstrations; `next_states` is required (an episode's last observation).
        dataset_id: Minari's `(namespace/)name-vN`; refused if it exists locally.
        rewards: shape (n,), one per pair; zeros if None.
        description: Minari's dataset description; default `metadata["description"]` or a
            summary.
        author: Minari's dataset metadata.
        author_email: Minari's dataset metadata.
        code_permalink: Minari's dataset metadata.
        data_format: Minari's storage backend: None for its default, "hdf5" (what the
            extra installs and the tests cover), or "arrow" / "parquet" (need pyarrow).

    Episodes whose ids `metadata["terminated_episodes"]` lists end in a termination; every
    other episode is truncated at its end.
    """
    minari = _minari()
    from gymnasium.spaces import Box
    from minari.data_collector import EpisodeBuffer
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.storage.datasets_root_dir import get_dataset_path

    if not isinstance(demos, Demonstrations):
        raise MixiocError(f"to_minari needs Demonstrations, got {type(demos).__name__}")
    if demos.unlabelled is not None and demos.unlabelled.any():
        raise MixiocError(f"to_minari cannot store unlabelled pairs ({int(demos.unlabelled.sum())}"
                          " here) yet: Minari's labels are optimal or not; save them with "
                          "Demonstrations.save instead")
    if demos.next_states is None:
        raise MixiocError("to_minari needs next_states: a Minari episode of T steps stores "
                          "T + 1 observations, and the last one is a next state")
    try:
        parse_dataset_id(dataset_id)
    except (TypeError, ValueError):
        raise MixiocError(f"dataset_id must look like '(namespace/)name-v0', "
                          f"got {dataset_id!r}") from None
    if os.path.exists(get_dataset_path(dataset_id)):
        raise MixiocError(f"a Minari dataset {dataset_id!r} already exists under "
                          f"{_datasets_root()}; delete it or give another id or version")
    rewards = _check_rewards(rewards, demos.n)
    terminated_rows = _terminated_rows(demos)

    observation_dtype = np.result_type(demos.states.dtype, demos.next_states.dtype)
    buffers, episode_metadata = [], []
    for rows in _runs(demos, observation_dtype):
        last = int(rows[-1])
        observations = np.concatenate([demos.states[rows], demos.next_states[last:last + 1]])
        ends = np.zeros(len(rows), dtype=bool)
        ends[-1] = True
        terminated = last in terminated_rows
        # Minari's infos are aligned with observations (T + 1 entries); the last repeats.
        labels = np.append(demos.optimal[rows], demos.optimal[last])
        infos = {LABEL_KEY: labels}
        actions = demos.controls[rows]
        if demos.executed_controls is not None:
            # Minari's actions drove the environment: the executed ones; the demonstrated
            # (clean) ones travel in the infos, aligned with observations like the labels.
            actions = demos.executed_controls[rows]
            infos[DEMONSTRATED_KEY] = np.concatenate([demos.controls[rows],
                                                      demos.controls[last:last + 1]])
        buffers.append(EpisodeBuffer(
            observations=observations.astype(observation_dtype),
            actions=actions,
            rewards=rewards[rows],
            terminations=ends & terminated,
            truncations=ends & (not terminated),
            infos=infos,
        ))
        facts = {}
        if demos.episode_ids is not None:
            facts[EPISODE_ID_KEY] = int(demos.episode_ids[last])
        if np.all(labels == labels[0]):
            facts[LABEL_KEY] = bool(labels[0])
        episode_metadata.append(facts)

    if description is None:
        description = demos.metadata.get("description") or (
            f"mixioc demonstrations: {demos.n} pairs, {demos.n_optimal} optimal"
            + (f", task {demos.metadata['task']}" if "task" in demos.metadata else ""))
    unbounded = dict(low=-np.inf, high=np.inf)
    finished = False
    try:
        with warnings.catch_warnings():
            for message in _NONE_FIELD_WARNINGS:
                warnings.filterwarnings("ignore", message=message, category=UserWarning)
            dataset = minari.create_dataset_from_buffers(
                dataset_id, buffers,
                observation_space=Box(shape=(demos.state_dim,), dtype=observation_dtype,
                                      **unbounded),
                action_space=Box(shape=(demos.control_dim,), dtype=demos.controls.dtype,
                                 **unbounded),
                description=str(description), author=author, author_email=author_email,
                code_permalink=code_permalink, data_format=data_format)
        dataset.storage.update_metadata({METADATA_KEY: {
            "format": FORMAT_NAME, "version": FORMAT_VERSION, "metadata": demos.metadata,
            "has_episode_ids": demos.episode_ids is not None}})
        dataset.storage.update_episode_metadata(episode_metadata, range(len(buffers)))
        finished = True
    except ImportError as error:
        raise MixiocError(f"Minari's storage backend is missing ({error}); "
                          f"`pip install mixioc[minari]`") from None
    except ValueError as error:
        raise MixiocError(f"Minari refused dataset {dataset_id!r}: {error}") from None
    finally:
        if not finished:
            with contextlib.suppress(FileNotFoundError):
                shutil.rmtree(get_dataset_path(dataset_id))  # leave no half-written dataset
    return dataset


def _check_rule(quality) -> None:
    if quality is None:
        return
    if not isinstance(quality, dict) or len(quality) != 1 or next(iter(quality)) not in \
            QUALITY_RULES:
        raise MixiocError(f"quality must be {{'episodes': [ids...]}} or "
                          f"{{'return_quantile': q}}, got {quality!r}")
    if "episodes" in quality:
        ids = quality["episodes"]
        if isinstance(ids, str | bytes) or not all(
                isinstance(e, numbers.Integral) and not isinstance(e, bool)
                for e in np.asarray(ids, dtype=object).ravel()):
            raise MixiocError(f"quality['episodes'] must be a list of episode ids, got {ids!r}")
    else:
        q = quality["return_quantile"]
        if isinstance(q, bool) or not isinstance(q, numbers.Real) or not 0.0 <= q <= 1.0:
            raise MixiocError(f"quality['return_quantile'] must be a number in [0, 1], got {q!r}")


def _open(minari, dataset_or_id):
    if isinstance(dataset_or_id, minari.MinariDataset):
        return dataset_or_id
    if not isinstance(dataset_or_id, str):
        raise MixiocError(f"from_minari needs a dataset id or a minari.MinariDataset, "
                          f"got {type(dataset_or_id).__name__}")
    try:
        return minari.load_dataset(dataset_or_id, download=False)
    except FileNotFoundError:
        raise MixiocError(f"no local Minari dataset {dataset_or_id!r} under {_datasets_root()} "
                          f"(set MINARI_DATASETS_PATH; mixioc never downloads)") from None
    except ImportError as error:
        raise MixiocError(f"Minari's storage backend is missing ({error}); "
                          f"`pip install mixioc[minari]`") from None
    except (TypeError, ValueError) as error:
        raise MixiocError(f"cannot read Minari dataset {dataset_or_id!r}: {error}") from None


def _check_space(space, what: str, dataset_id: str) -> None:
    from gymnasium.spaces import Box

    if not isinstance(space, Box) or len(space.shape) != 1:
        raise MixiocError(f"Minari dataset {dataset_id!r} has {what} space {space}; mixioc "
                          f"reads only Box spaces of shape (d,)")


def _episode_labels(episode, facts: dict, steps: int, dataset_id: str) -> np.ndarray | None:
    """The stored quality of each step: per-step infos, else the episode's metadata label."""
    infos = episode.infos or {}
    if LABEL_KEY in infos:
        labels = np.asarray(infos[LABEL_KEY])
        if labels.dtype != np.bool_ or labels.shape not in ((steps,), (steps + 1,)):
            raise MixiocError(f"Minari dataset {dataset_id!r}, episode {episode.id}: "
                              f"infos['{LABEL_KEY}'] must be booleans, {steps} or {steps + 1} "
                              f"of them, got dtype {labels.dtype} and shape {labels.shape}")
        return labels[:steps]
    if LABEL_KEY in facts:
        return np.full(steps, bool(facts[LABEL_KEY]))
    return None


def from_minari(dataset_or_id, quality: dict | None = None) -> Demonstrations:
    """Read a local Minari dataset as `Demonstrations`.

    Pairs are (observations[t], actions[t]) with next state observations[t + 1], episode by
    episode in Minari's order. Episode ids are those `to_minari` stored, else Minari's.

    Args:
        dataset_or_id: a `minari.MinariDataset`, or the id of a dataset under
            `$MINARI_DATASETS_PATH` (never downloaded).
        quality: how to tell optimal pairs; None uses the stored labels (`infos["optimal"]`,
            else episode metadata `optimal`). A rule overrides stored labels:
            `{"episodes": [ids...]}`: the pairs of those episodes are optimal, the rest not;
            `{"return_quantile": q}`: episodes whose return (sum of rewards) is at or above the
            q-quantile of all episodes' returns are optimal.
    """
    minari = _minari()
    _check_rule(quality)
    dataset = _open(minari, dataset_or_id)
    name = dataset.id
    _check_space(dataset.observation_space, "observation", name)
    _check_space(dataset.action_space, "action", name)
    try:
        dataset_facts = dataset.storage.metadata
        episode_facts = list(dataset.storage.get_episode_metadata(dataset.episode_indices))
        episodes = list(dataset.iterate_episodes())
    except ImportError as error:
        raise MixiocError(f"Minari's storage backend is missing ({error}); "
                          f"`pip install mixioc[minari]`") from None
    ours = dataset_facts.get(METADATA_KEY) or {}

    parts = {"states": [], "next_states": [], "controls": [], "labels": [], "ids": [],
             "rewards": [], "demonstrated": []}
    unlabelled, terminated = 0, []
    for episode, facts in zip(episodes, episode_facts, strict=True):
        observations, actions = episode.observations, episode.actions
        steps = len(episode.rewards)
        if not isinstance(observations, np.ndarray) or not isinstance(actions, np.ndarray):
            raise MixiocError(f"Minari dataset {name!r}, episode {episode.id}: observations "
                              f"and actions must be arrays")
        if observations.shape[:1] != (steps + 1,) or actions.shape[:1] != (steps,):
            raise MixiocError(f"Minari dataset {name!r}, episode {episode.id}: {steps} rewards "
                              f"need {steps + 1} observations and {steps} actions, got "
                              f"{observations.shape[0]} and {actions.shape[0]}")
        if steps == 0:
            continue
        labels = _episode_labels(episode, facts, steps, name)
        unlabelled += labels is None
        episode_id = int(facts.get(EPISODE_ID_KEY, episode.id))
        if bool(np.asarray(episode.terminations)[-1]):
            terminated.append(episode_id)
        parts["states"].append(observations[:-1])
        parts["next_states"].append(observations[1:])
        demonstrated = (episode.infos or {}).get(DEMONSTRATED_KEY)
        if demonstrated is not None:
            demonstrated = np.asarray(demonstrated)
            if demonstrated.shape[:1] not in ((steps,), (steps + 1,)) or \
                    demonstrated.shape[1:] != actions.shape[1:]:
                raise MixiocError(f"Minari dataset {name!r}, episode {episode.id}: "
                                  f"infos['{DEMONSTRATED_KEY}'] has shape {demonstrated.shape}, "
                                  f"its actions {actions.shape}")
            parts["demonstrated"].append(demonstrated[:steps])
        else:
            parts["demonstrated"].append(None)
        parts["controls"].append(actions)
        parts["labels"].append(labels)
        parts["ids"].append(np.full(steps, episode_id, dtype=np.int64))
        parts["rewards"].append(np.asarray(episode.rewards, dtype=np.float64))
    if not parts["states"]:
        raise MixiocError(f"Minari dataset {name!r} has no steps")
    episode_ids = np.concatenate(parts["ids"])

    if quality is not None:
        optimal = _apply_rule(quality, episode_ids, np.concatenate(parts["rewards"]), name)
    elif unlabelled:
        raise MixiocError(
            f"{unlabelled} of {len(parts['labels'])} episodes of Minari dataset {name!r} have "
            f"no quality labels; pass quality={{'episodes': [ids...]}} or "
            f"quality={{'return_quantile': q}}")
    else:
        optimal = np.concatenate(parts["labels"])

    if ours:
        metadata = dict(ours.get("metadata", {}))
    else:
        metadata = {"minari_dataset_id": name}
        if dataset_facts.get("description"):
            metadata["description"] = str(dataset_facts["description"])
        if terminated:
            metadata["terminated_episodes"] = terminated
    if quality is not None:
        (rule, value), = quality.items()
        metadata["quality_rule"] = {rule: np.asarray(value).tolist()}  # JSON: ints or a float
    executed = None
    if any(d is not None for d in parts["demonstrated"]):
        # The actions were executed; where an episode kept its demonstrated controls apart,
        # those are the demonstrations (elsewhere the executed ones were demonstrated).
        executed = np.concatenate(parts["controls"])
        parts["controls"] = [a if d is None else d.astype(a.dtype)
                             for a, d in zip(parts["controls"], parts["demonstrated"],
                                             strict=True)]
    return Demonstrations(
        executed_controls=executed,
        states=np.concatenate(parts["states"]),
        controls=np.concatenate(parts["controls"]),
        optimal=optimal,
        episode_ids=episode_ids if ours.get("has_episode_ids", True) else None,
        next_states=np.concatenate(parts["next_states"]),
        metadata=metadata,
    )


def _apply_rule(quality: dict, episode_ids: np.ndarray, rewards: np.ndarray,
                dataset_id: str) -> np.ndarray:
    """Per pair: is its episode optimal under `quality` (checked by `_check_rule`)?"""
    present = np.unique(episode_ids)
    if "episodes" in quality:
        chosen = np.asarray(quality["episodes"], dtype=np.int64).ravel()
        unknown = sorted(set(chosen.tolist()) - set(present.tolist()))
        if unknown:
            raise MixiocError(f"quality['episodes'] names episodes not in Minari dataset "
                              f"{dataset_id!r}: {unknown}")
        return np.isin(episode_ids, chosen)
    if not np.all(np.isfinite(rewards)):
        raise MixiocError(f"Minari dataset {dataset_id!r} has NaN or inf rewards; "
                          f"quality['return_quantile'] needs finite returns")
    # An episode's return sums the rewards of all its pairs (to_minari may split it in runs).
    index = np.searchsorted(present, episode_ids)
    returns = np.bincount(index, weights=rewards, minlength=len(present))
    threshold = np.quantile(returns, float(quality["return_quantile"]))
    return (returns >= threshold)[index]
