"""Demonstrations of mixed quality: the one data type the package passes around."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_npz, read_npz

FORMAT_NAME = "mixioc-demonstrations"
FORMAT_VERSION = 3
"""Version 2 added the optional `executed_controls`; a file without them is written as
version 1, so older readers still take it."""


def _float_matrix(name: str, value) -> np.ndarray:
    try:
        array = np.asarray(value)
    except Exception as error:  # ragged nested lists, for one
        raise MixiocError(f"{name} is not a rectangular array: {error}") from None
    if array.dtype == object or not (np.issubdtype(array.dtype, np.floating)
                                     or np.issubdtype(array.dtype, np.integer)):
        raise MixiocError(f"{name} must be a numeric array, got dtype {array.dtype}")
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2:
        raise MixiocError(f"{name} must have shape (n, d), got {array.shape}")
    if array.shape[1] == 0 and array.shape[0] > 0:
        raise MixiocError(f"{name} has rows of width 0: shape {array.shape}")
    array = array.astype(np.float32 if array.dtype != np.float64 else np.float64)
    if not np.all(np.isfinite(array)):
        bad = int(np.argwhere(~np.all(np.isfinite(array), axis=1))[0, 0])
        raise MixiocError(f"{name} contains NaN or inf (first at row {bad})")
    return array


def _optional_like(name: str, value, other_name: str, other: np.ndarray):
    """An optional array that must have the shape of `other` (None stays None)."""
    if value is None:
        return None
    array = _float_matrix(name, value)
    if array.shape != other.shape:
        raise MixiocError(f"{name} has shape {array.shape}, {other_name} has {other.shape}")
    return array


@dataclasses.dataclass(frozen=True, eq=False)
class Demonstrations:
    """State-control pairs, each labelled optimal or sub-optimal.

    Attributes:
        states: x, shape (n, d_x).
        controls: u, shape (n, d_u), the control applied at `states`.
        optimal: shape (n,), bool; True for pairs from the expert (D+), False for D-.
        episode_ids: shape (n,), int, which episode each pair came from; None if unknown.
        next_states: shape (n, d_x), the state one step later, where known (needed only to
            learn dynamics); None if unknown.
        metadata: free-form JSON-serialisable facts (task, units, how the data were made).
        executed_controls: shape (n, d_u), the control the system actually received, where
            it differs from the demonstrated one (a demonstrator driven with injected noise
            demonstrates its clean control but executes the noisy one); the dynamics are
            learned from these. None: the demonstrated controls were executed.
        unlabelled: shape (n,), bool; True for pairs whose quality nobody labelled (a pool
            of mixed episodes). They are not optimal (`optimal` is False there), and not
            evidence against the policy either: IOCfDMQ's hinge skips them, every method's
            dynamics learn from them, and DWBC and ISW-BC read them as their unlabelled set.
            None: every pair is labelled.
    """

    states: np.ndarray
    controls: np.ndarray
    optimal: np.ndarray
    episode_ids: np.ndarray | None = None
    next_states: np.ndarray | None = None
    metadata: dict = dataclasses.field(default_factory=dict)
    executed_controls: np.ndarray | None = None
    unlabelled: np.ndarray | None = None

    def __post_init__(self):
        states = _float_matrix("states", self.states)
        controls = _float_matrix("controls", self.controls)
        n = states.shape[0]
        if n == 0:
            raise MixiocError("demonstrations are empty: states has no rows")
        if controls.shape[0] != n:
            raise MixiocError(f"states has {n} rows but controls has {controls.shape[0]}")
        optimal = np.asarray(self.optimal)
        if optimal.dtype != np.bool_:
            raise MixiocError(f"optimal must be a boolean array, got dtype {optimal.dtype}")
        if optimal.shape != (n,):
            raise MixiocError(f"optimal must have shape ({n},), got {optimal.shape}")
        episode_ids = self.episode_ids
        if episode_ids is not None:
            episode_ids = np.asarray(episode_ids)
            if not np.issubdtype(episode_ids.dtype, np.integer):
                raise MixiocError(f"episode_ids must be integers, got dtype {episode_ids.dtype}")
            if episode_ids.shape != (n,):
                raise MixiocError(f"episode_ids must have shape ({n},), got {episode_ids.shape}")
            episode_ids = episode_ids.astype(np.int64)
        unlabelled = self.unlabelled
        if unlabelled is not None:
            unlabelled = np.asarray(unlabelled)
            if unlabelled.dtype != np.bool_ or unlabelled.shape != (n,):
                raise MixiocError(f"unlabelled must be a boolean array of shape ({n},), got "
                                  f"dtype {unlabelled.dtype} and shape {unlabelled.shape}")
            if np.any(unlabelled & optimal):
                raise MixiocError("a pair cannot be both optimal and unlabelled: "
                                  f"{int(np.sum(unlabelled & optimal))} are")
        next_states = _optional_like("next_states", self.next_states, "states", states)
        executed = _optional_like("executed_controls", self.executed_controls, "controls",
                                  controls)
        try:
            json.dumps(self.metadata)
        except TypeError as error:
            raise MixiocError(f"metadata must be JSON-serialisable: {error}") from None
        for name, value in [("states", states), ("controls", controls), ("optimal", optimal),
                            ("episode_ids", episode_ids), ("next_states", next_states),
                            ("executed_controls", executed), ("unlabelled", unlabelled)]:
            if value is not None:
                value = np.array(value)  # a private copy: the container is immutable
                value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def n(self) -> int:
        return self.states.shape[0]

    @property
    def state_dim(self) -> int:
        return self.states.shape[1]

    @property
    def control_dim(self) -> int:
        return self.controls.shape[1]

    @property
    def n_optimal(self) -> int:
        return int(self.optimal.sum())

    @property
    def n_suboptimal(self) -> int:
        """Pairs not labelled optimal (the labelled sub-optimal and the unlabelled ones)."""
        return self.n - self.n_optimal

    @property
    def labelled_suboptimal(self) -> np.ndarray:
        """Per pair, whether it is labelled sub-optimal (D-: not optimal, not unlabelled)."""
        if self.unlabelled is None:
            return ~self.optimal
        return ~self.optimal & ~self.unlabelled

    def __len__(self) -> int:
        return self.n

    def __repr__(self) -> str:
        return (f"Demonstrations(n={self.n}, optimal={self.n_optimal}, "
                f"suboptimal={self.n_suboptimal}, d_x={self.state_dim}, d_u={self.control_dim})")

    def subset(self, rows) -> Demonstrations:
        """The pairs at `rows` (a boolean mask or an index array)."""
        rows = np.asarray(rows)

        def pick(array):
            return None if array is None else array[rows]

        return Demonstrations(self.states[rows], self.controls[rows], self.optimal[rows],
                              pick(self.episode_ids), pick(self.next_states), dict(self.metadata),
                              pick(self.executed_controls), pick(self.unlabelled))

    def optimal_only(self) -> Demonstrations:
        """The optimal pairs (D+); refused if there are none."""
        if self.n_optimal == 0:
            raise MixiocError("demonstrations have no optimal pairs")
        return self.subset(self.optimal)

    def relabelled_optimal(self) -> Demonstrations:
        """Every pair marked optimal: what a method that ignores quality sees."""
        return dataclasses.replace(self, optimal=np.ones(self.n, dtype=bool), unlabelled=None)

    # --- the on-disk format (docs/DATA_FORMAT.md) ---------------------------------------------

    def save(self, path) -> None:
        """Write an npz file atomically; see docs/DATA_FORMAT.md for the schema."""
        arrays = {"states": self.states, "controls": self.controls, "optimal": self.optimal}
        if self.episode_ids is not None:
            arrays["episode_ids"] = self.episode_ids
        if self.next_states is not None:
            arrays["next_states"] = self.next_states
        version = 1
        if self.executed_controls is not None:
            arrays["executed_controls"] = self.executed_controls
            version = 2
        if self.unlabelled is not None:
            arrays["unlabelled"] = self.unlabelled
            version = 3
        header = {"format": FORMAT_NAME, "version": version, "metadata": self.metadata}
        atomic_write_npz(path, header, arrays)

    @classmethod
    def load(cls, path) -> Demonstrations:
        """Read a file written by `save` (versions 1 to 3); damage is refused in one line."""
        header, arrays = read_npz(path, FORMAT_NAME, FORMAT_VERSION, what="demonstration file")
        for name in ("states", "controls", "optimal"):
            if name not in arrays:
                raise MixiocError(f"demonstration file {path} has no '{name}' array")
        return cls(arrays["states"], arrays["controls"], arrays["optimal"],
                   arrays.get("episode_ids"), arrays.get("next_states"),
                   header.get("metadata", {}), arrays.get("executed_controls"),
                   arrays.get("unlabelled"))

    @classmethod
    def concatenate(cls, parts: list[Demonstrations], metadata: dict | None = None
                    ) -> Demonstrations:
        """The pairs of every part, in order, as one set.

        Episode ids are offset so that episodes of different parts never share an id (a part
        without ids gets one id per pair). `next_states` survive only if every part has them;
        parts without `executed_controls` executed their demonstrated controls, and parts
        without `unlabelled` are labelled throughout. Parts of other
        state or control sizes are refused.
        """
        if not parts:
            raise MixiocError("no demonstrations to concatenate")
        first = parts[0]
        for i, part in enumerate(parts[1:], start=1):
            if (part.state_dim, part.control_dim) != (first.state_dim, first.control_dim):
                raise MixiocError(f"demonstration set {i} has d_x = {part.state_dim}, d_u = "
                                  f"{part.control_dim}; set 0 has d_x = {first.state_dim}, "
                                  f"d_u = {first.control_dim}")
        ids, offset = [], 0
        for part in parts:
            own = (np.arange(part.n) if part.episode_ids is None
                   else part.episode_ids - part.episode_ids.min())
            ids.append(own + offset)
            offset += int(own.max()) + 1
        nexts = None
        if all(part.next_states is not None for part in parts):
            nexts = np.concatenate([part.next_states for part in parts])
        executed = None
        if any(part.executed_controls is not None for part in parts):
            executed = np.concatenate([part.controls if part.executed_controls is None
                                       else part.executed_controls for part in parts])
        unlabelled = None
        if any(part.unlabelled is not None for part in parts):
            unlabelled = np.concatenate([np.zeros(part.n, bool) if part.unlabelled is None
                                         else part.unlabelled for part in parts])
        return cls(np.concatenate([part.states for part in parts]),
                   np.concatenate([part.controls for part in parts]),
                   np.concatenate([part.optimal for part in parts]),
                   np.concatenate(ids), nexts,
                   metadata if metadata is not None else {"parts": [p.metadata for p in parts]},
                   executed, unlabelled)


def check_against_system(demos: Demonstrations, state_dim: int, control_dim: int) -> None:
    """Refuse demonstrations whose dimensions disagree with the system's."""
    if demos.state_dim != state_dim:
        raise MixiocError(f"demonstrations have d_x = {demos.state_dim}, the system {state_dim}")
    if demos.control_dim != control_dim:
        raise MixiocError(f"demonstrations have d_u = {demos.control_dim}, but the system's G "
                          f"and R have d_u = {control_dim}")
