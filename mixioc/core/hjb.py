"""A grid solver of the HJB equation (eq. 3) for low-dimensional control-affine systems.

The solver works on the discrete-time problem that a simulator with step `step(x, u)` defines,

    V(x) = max_{u in box}  dt (q(x) - 1/2 u^T R u) + gamma V(step(x, u)),  gamma = exp(-dt / tau),

the rectangle-rule discretisation of eq. 1, so V is in the units of eq. 1's integral (a return of
per-step rewards q - 1/2 u^T R u is V / dt). As dt -> 0 with the Euler step this tends to eq. 3.

V lives on a tensor grid (per-dimension lows, highs, counts) and is read between nodes by
multilinear interpolation (a semi-Lagrangian scheme); periodic dimensions wrap, the others clamp.
It is found by modified policy iteration: a greedy improvement over a discrete set of controls
(a tensor product of `control_levels` levels per control dimension), refined by golden-section
search around the best level, then many cheap policy-evaluation sweeps with precomputed
interpolation indices and weights. Policy iteration from V = 0 needs many improvements on a
swing-up problem, so the solver first solves on coarser grids and starts each finer one from the
coarser solution. Each grid's solve is one `jax.jit`.

One concept: the grid solver, whose grid, interpolation and iteration are one algorithm.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_npz, read_npz
from mixioc.core.system import AbstractSystem

StateReward = Callable[[jax.Array], jax.Array]
"""q: state (d_x,) -> scalar."""
Step = Callable[[jax.Array, jax.Array], jax.Array]
"""One simulator step: state (d_x,), control (d_u,) -> next state (d_x,)."""

FORMAT_NAME = "mixioc-hjb-solution"
FORMAT_VERSION = 1
_MIN_COARSE_COUNT = 9
_INVERSE_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


class HJBSolution(eqx.Module):
    """A value function on a grid and its greedy policy.

    Attributes:
        values: V at the grid nodes, shape `counts` (C order, dimension 0 slowest).
        iterations: policy-iteration steps the solver took on the finest grid.
        bellman_residual: max over nodes of |T V - V| at the last improvement, T the Bellman
            operator; max |V - V*| <= 1 / (1 - gamma) times this.
        lows, highs, counts: the grid per state dimension. A periodic dimension has `counts`
            nodes spaced (high - low) / count apart (high itself is low again); any other has
            nodes at both ends.
        periods: per state dimension, its period, 0 for none.
        step, state_reward: the simulator step and q(x) the solution was computed for.
        control_cost: R.
        control_low, control_high: the box of controls searched.
        control_levels: levels per control dimension in the discrete search.
        refine_iterations: golden-section iterations per control dimension after it.
        dt, gamma: time step and per-step discount exp(-dt / tau).
    """

    values: jax.Array
    iterations: jax.Array
    bellman_residual: jax.Array
    lows: tuple[float, ...] = eqx.field(static=True)
    highs: tuple[float, ...] = eqx.field(static=True)
    counts: tuple[int, ...] = eqx.field(static=True)
    periods: tuple[float, ...] = eqx.field(static=True)
    step: Step = eqx.field(static=True)
    state_reward: StateReward = eqx.field(static=True)
    control_cost: tuple[tuple[float, ...], ...] = eqx.field(static=True)
    control_low: tuple[float, ...] = eqx.field(static=True)
    control_high: tuple[float, ...] = eqx.field(static=True)
    control_levels: int = eqx.field(static=True)
    refine_iterations: int = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    gamma: float = eqx.field(static=True)

    # --- the grid ------------------------------------------------------------------------------

    @property
    def state_dim(self) -> int:
        return len(self.counts)

    @property
    def spacing(self) -> tuple[float, ...]:
        """Distance between neighbouring nodes, per state dimension."""
        return tuple((h - l) / (n if p > 0 else n - 1)
                     for l, h, n, p in zip(self.lows, self.highs, self.counts, self.periods,
                                           strict=True))

    @property
    def axes(self) -> tuple[np.ndarray, ...]:
        """The node coordinates of each state dimension, shapes (counts[i],)."""
        return tuple(np.float32(l + h * np.arange(n))
                     for l, h, n in zip(self.lows, self.spacing, self.counts, strict=True))

    def grid_states(self) -> jax.Array:
        """All nodes, shape (prod(counts), d_x), in the order of `values.ravel()`."""
        mesh = jnp.meshgrid(*(jnp.asarray(a) for a in self.axes), indexing="ij")
        return jnp.stack([m.ravel() for m in mesh], axis=-1)

    def _corners(self, state: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Flat node indices (2^d,) and multilinear weights (2^d,) that interpolate at `state`."""
        lower, upper, fraction = [], [], []
        for i, (low, h, n, p) in enumerate(
                zip(self.lows, self.spacing, self.counts, self.periods, strict=True)):
            s = (state[i] - low) / h
            if p > 0:
                base = jnp.floor(s)
                fraction.append(s - base)
                base = jnp.mod(base.astype(jnp.int32), n)
                lower.append(base)
                upper.append(jnp.where(base + 1 == n, 0, base + 1))
            else:
                # Clamping: a state beyond the grid takes the boundary value.
                s = jnp.clip(s, 0.0, n - 1.0)
                base = jnp.minimum(jnp.floor(s), n - 2.0)
                fraction.append(s - base)
                base = base.astype(jnp.int32)
                lower.append(base)
                upper.append(base + 1)
        strides = np.cumprod((1,) + self.counts[:0:-1])[::-1]
        indices, weights = [], []
        for corner in itertools.product((0, 1), repeat=self.state_dim):
            index, weight = 0, 1.0
            for i, c in enumerate(corner):
                index = index + int(strides[i]) * (upper[i] if c else lower[i])
                weight = weight * (fraction[i] if c else 1.0 - fraction[i])
            indices.append(index)
            weights.append(weight)
        return jnp.stack(indices), jnp.stack(weights)

    def _interpolate(self, values_flat: jax.Array, state: jax.Array) -> jax.Array:
        indices, weights = self._corners(state)
        return weights @ values_flat[indices]

    # --- the Bellman operator ----------------------------------------------------------------

    def _stage_reward(self, state: jax.Array, control: jax.Array) -> jax.Array:
        cost = jnp.asarray(self.control_cost, control.dtype)
        return self.dt * (self.state_reward(state) - 0.5 * control @ cost @ control)

    def _q_value(self, values_flat, state, control) -> jax.Array:
        """dt (q(x) - 1/2 u^T R u) + gamma V(step(x, u)) for one state and control."""
        next_value = self._interpolate(values_flat, self.step(state, control))
        return self._stage_reward(state, control) + self.gamma * next_value

    def _candidate_controls(self) -> jax.Array:
        levels = [np.linspace(l, h, self.control_levels, dtype=np.float32)
                  for l, h in zip(self.control_low, self.control_high, strict=True)]
        mesh = np.meshgrid(*levels, indexing="ij")
        return jnp.asarray(np.stack([m.ravel() for m in mesh], axis=-1))

    def _greedy_one(self, values_flat, state) -> tuple[jax.Array, jax.Array]:
        """The maximiser of the Bellman right-hand side at one state, and the maximum."""
        candidates = self._candidate_controls()
        q_values = jax.vmap(lambda u: self._q_value(values_flat, state, u))(candidates)
        best = jnp.argmax(q_values)
        control, best_q = candidates[best], q_values[best]
        low = jnp.asarray(self.control_low, jnp.float32)
        high = jnp.asarray(self.control_high, jnp.float32)
        level_gap = (high - low) / (self.control_levels - 1)

        def objective(u):
            return self._q_value(values_flat, state, u)

        # Golden-section search, one control coordinate at a time, within one level either side
        # of the discrete best; kept only where it improves on that best (the interpolated
        # objective is piecewise smooth, so the bracket need not be unimodal).
        for j in range(len(self.control_low)):
            a = jnp.maximum(low[j], control[j] - level_gap[j])
            b = jnp.minimum(high[j], control[j] + level_gap[j])
            c = b - _INVERSE_GOLDEN * (b - a)
            d = a + _INVERSE_GOLDEN * (b - a)
            base = control
            fc, fd = objective(base.at[j].set(c)), objective(base.at[j].set(d))

            def shrink(_, bracket, base=base, j=j):
                a, b, c, d, fc, fd = bracket
                keep_left = fc > fd
                a, b = jnp.where(keep_left, a, c), jnp.where(keep_left, d, b)
                new = jnp.where(keep_left, b - _INVERSE_GOLDEN * (b - a),
                                a + _INVERSE_GOLDEN * (b - a))
                f_new = objective(base.at[j].set(new))
                c, d = jnp.where(keep_left, new, d), jnp.where(keep_left, c, new)
                fc, fd = jnp.where(keep_left, f_new, fd), jnp.where(keep_left, fc, f_new)
                return a, b, c, d, fc, fd

            a, b, c, d, fc, fd = jax.lax.fori_loop(0, self.refine_iterations, shrink,
                                                   (a, b, c, d, fc, fd))
            refined, refined_q = jnp.where(fc > fd, c, d), jnp.maximum(fc, fd)
            better = refined_q > best_q
            control = jnp.where(better, base.at[j].set(refined), control)
            best_q = jnp.where(better, refined_q, best_q)
        return control, best_q

    # --- public, batched -----------------------------------------------------------------------

    def _batch(self, states) -> jax.Array:
        states = jnp.asarray(states, jnp.float32)
        if states.ndim != 2 or states.shape[1] != self.state_dim:
            raise MixiocError(f"states must have shape (n, {self.state_dim}), got {states.shape}")
        return states

    @eqx.filter_jit
    def value(self, states: jax.Array) -> jax.Array:
        """V at `states`, shape (n, d_x) -> (n,), by multilinear interpolation."""
        states = self._batch(states)
        flat = self.values.ravel()
        return jax.vmap(lambda x: self._interpolate(flat, x))(states)

    @eqx.filter_jit
    def policy(self, states: jax.Array) -> jax.Array:
        """The greedy one-step-lookahead control at `states`, shape (n, d_x) -> (n, d_u).

        argmax over the box of dt (q(x) - 1/2 u^T R u) + gamma V(step(x, u)), the discrete-time
        counterpart of eq. 5: the discrete levels first, then golden-section refinement, so the
        control is not quantised to the levels.
        """
        states = self._batch(states)
        flat = self.values.ravel()
        return jax.vmap(lambda x: self._greedy_one(flat, x)[0])(states)

    # --- caching -------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> None:
        """Write the grid and settings to an .npz, atomically (temp file, then os.replace)."""
        header = dict(
            format=FORMAT_NAME, version=FORMAT_VERSION, lows=list(self.lows),
            highs=list(self.highs), counts=list(self.counts), periods=list(self.periods),
            control_cost=[list(row) for row in self.control_cost],
            control_low=list(self.control_low), control_high=list(self.control_high),
            control_levels=self.control_levels, refine_iterations=self.refine_iterations,
            dt=self.dt, gamma=self.gamma,
        )
        atomic_write_npz(path, header, dict(
            values=np.asarray(self.values), iterations=np.asarray(self.iterations),
            bellman_residual=np.asarray(self.bellman_residual)))

    @classmethod
    def load(cls, path: str | os.PathLike, system: AbstractSystem,
             state_reward: StateReward, step: Step | None = None) -> HJBSolution:
        """Read a solution written by `save`; `system`, `state_reward`, `step` as for `solve_hjb`.

        Raises MixiocError if the file is missing, corrupt, or was solved for another R or d_x.
        """
        header, arrays = read_npz(path, FORMAT_NAME, FORMAT_VERSION, "HJB solution")
        try:
            counts = tuple(int(n) for n in header["counts"])
            fields = dict(
                lows=tuple(float(v) for v in header["lows"]),
                highs=tuple(float(v) for v in header["highs"]),
                periods=tuple(float(v) for v in header["periods"]),
                control_cost=tuple(tuple(float(v) for v in row)
                                   for row in header["control_cost"]),
                control_low=tuple(float(v) for v in header["control_low"]),
                control_high=tuple(float(v) for v in header["control_high"]),
                control_levels=int(header["control_levels"]),
                refine_iterations=int(header["refine_iterations"]),
                dt=float(header["dt"]), gamma=float(header["gamma"]),
            )
            values = np.asarray(arrays["values"], np.float32)
            iterations, residual = arrays["iterations"], arrays["bellman_residual"]
        except (KeyError, TypeError, ValueError) as error:
            raise MixiocError(f"HJB solution {path} has a corrupt header or arrays "
                              f"({type(error).__name__}: {error})") from None
        if values.shape != counts or not np.all(np.isfinite(values)):
            raise MixiocError(f"HJB solution {path} is corrupt: values of shape {values.shape} "
                              f"for grid {counts}, or not finite")
        if len(counts) != system.state_dim:
            raise MixiocError(f"HJB solution {path} was solved for d_x = {len(counts)}, the "
                              f"system has {system.state_dim}")
        if np.shape(fields["control_cost"]) != system.control_cost.shape or not np.allclose(
                fields["control_cost"], system.control_cost):
            raise MixiocError(f"HJB solution {path} was solved for another control cost R")
        step = _EulerStep(system, fields["dt"]) if step is None else step
        return cls(values=jnp.asarray(values), iterations=jnp.asarray(iterations),
                   bellman_residual=jnp.asarray(residual), counts=counts, step=step,
                   state_reward=state_reward, **fields)


class _EulerStep(eqx.Module):
    """x + dt (F(x) + G(x) u); a module, not a closure, so that equal steps hit the jit cache."""

    system: AbstractSystem = eqx.field(static=True)
    dt: float = eqx.field(static=True)

    def __call__(self, state, control):
        return state + self.dt * (self.system.drift(state)
                                  + self.system.control_matrix(state) @ control)


@eqx.filter_jit
def _iterate(template: HJBSolution, max_iterations, evaluation_sweeps: int, tolerance,
             batch_size: int) -> HJBSolution:
    """Modified policy iteration from the template's values; returns it with values replaced."""
    states = template.grid_states()
    gamma = template.gamma

    def improve(values_flat):
        return jax.lax.map(lambda x: template._greedy_one(values_flat, x), states,
                           batch_size=batch_size)

    def evaluate(values_flat, controls):
        # The policy is fixed for the sweeps, so its interpolation stencil is computed once.
        next_states = jax.vmap(template.step)(states, controls)
        indices, weights = jax.vmap(template._corners)(next_states)
        rewards = jax.vmap(template._stage_reward)(states, controls)

        def sweep(_, v):
            return rewards + gamma * jnp.sum(weights * v[indices], axis=-1)

        return jax.lax.fori_loop(0, evaluation_sweeps, sweep, values_flat)

    def not_done(carry):
        values_flat, iteration, residual = carry
        # max |T V - V*| <= gamma / (1 - gamma) * residual: stop once that is below tolerance.
        bound = gamma / (1.0 - gamma) * residual
        scale = jnp.maximum(jnp.max(jnp.abs(values_flat)), 1e-12)
        return (iteration < max_iterations) & (bound > tolerance * scale)

    def iterate(carry):
        values_flat, iteration, _ = carry
        controls, improved = improve(values_flat)
        residual = jnp.max(jnp.abs(improved - values_flat))
        return evaluate(improved, controls), iteration + 1, residual

    start = (template.values.ravel(), jnp.asarray(0, jnp.int32),
             jnp.asarray(jnp.inf, jnp.float32))
    values_flat, iterations, residual = jax.lax.while_loop(not_done, iterate, start)
    return eqx.tree_at(lambda s: (s.values, s.iterations, s.bellman_residual), template,
                       (values_flat.reshape(template.counts), iterations, residual))


def solve_hjb(
    system: AbstractSystem,
    state_reward: StateReward,
    dt: float,
    lows,
    highs,
    counts,
    *,
    step: Step | None = None,
    control_box=None,
    control_levels: int = 41,
    refine_iterations: int = 16,
    evaluation_sweeps: int = 200,
    max_iterations: int = 100,
    tolerance: float = 1e-3,
    coarse_levels: int = 2,
    batch_size: int = 65536,
) -> HJBSolution:
    """Solve the discrete-time HJB equation (eq. 3 discretised as in the module docstring).

    Args:
        system: supplies R, tau (gamma = exp(-dt / tau)), the control box, the periodic
            dimensions, and, unless `step` is given, F and G for an explicit Euler step.
        state_reward: q(x), state (d_x,) -> scalar, JAX-traceable; the stage reward is
            dt * (q(x) - 1/2 u^T R u).
        dt: time step.
        lows, highs, counts: the grid, each of length d_x. A periodic dimension needs
            high - low equal to its period.
        step: the simulator step, state (d_x,), control (d_u,) -> next state (d_x,);
            default x + dt (F(x) + G(x) u).
        control_box: (low, high) to search, each (d_u,); default the system's control_bounds.
            Required for a system without bounds (give a box wide enough not to bind).
        control_levels: discrete levels per control dimension in the greedy improvement.
        refine_iterations: golden-section iterations per control dimension after the levels.
        evaluation_sweeps: policy-evaluation sweeps per improvement.
        max_iterations: cap on improvements, per grid level.
        tolerance: stop when the Bellman residual bounds max |V - V*| by tolerance * max |V|.
            float32 rounding floors that bound near 1e-4 for gamma = 0.99.
        coarse_levels: solve first on up to this many grids, each with about half the nodes per
            dimension of the next (none below 9 nodes), each solution starting the next.
        batch_size: grid nodes per vectorised chunk of the improvement (memory vs speed).

    Returns:
        An `HJBSolution`.

    Compilation is cached on the settings and on the identity of `step` and `state_reward`:
    pass the same function objects (not fresh lambdas) to reuse it across calls.
    """
    d_x = system.state_dim
    lows, highs, counts = _grid_argument(lows, "lows", d_x), _grid_argument(highs, "highs", d_x), \
        _grid_argument(counts, "counts", d_x)
    if not np.all(counts == np.round(counts)) or np.any(counts < 2):
        raise MixiocError(f"grid counts must be integers >= 2, got {counts.tolist()}")
    if not np.all(lows < highs):
        raise MixiocError(f"grid lows must be below highs, got lows {lows.tolist()}, "
                          f"highs {highs.tolist()}")
    for i, period in enumerate(system.periods):
        if period > 0 and not math.isclose(highs[i] - lows[i], period, rel_tol=1e-6):
            raise MixiocError(f"state dimension {i} is periodic with period {period}: its grid "
                              f"needs high - low = period, got {highs[i] - lows[i]}")
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise MixiocError(f"dt must be a positive finite number, got {dt}")
    if control_box is None:
        if system.control_bounds is None:
            raise MixiocError("the system has no control_bounds: the HJB solver searches a box "
                              "of controls, so pass control_box=(low, high)")
        control_box = system.control_bounds
    if len(control_box) != 2:
        raise MixiocError("control_box must be a pair (low, high)")
    d_u = system.control_dim
    try:
        box_low = np.broadcast_to(np.asarray(control_box[0], np.float64), (d_u,))
        box_high = np.broadcast_to(np.asarray(control_box[1], np.float64), (d_u,))
    except ValueError:
        raise MixiocError(f"control_box bounds must have shape ({d_u},)") from None
    if not (np.all(np.isfinite(box_low)) and np.all(np.isfinite(box_high))
            and np.all(box_low < box_high)):
        raise MixiocError("control_box must be finite with low < high in every dimension")
    for name, value, least in (("control_levels", control_levels, 2),
                               ("refine_iterations", refine_iterations, 0),
                               ("evaluation_sweeps", evaluation_sweeps, 1),
                               ("max_iterations", max_iterations, 1),
                               ("coarse_levels", coarse_levels, 0),
                               ("batch_size", batch_size, 1)):
        if int(value) != value or value < least:
            raise MixiocError(f"{name} must be an integer >= {least}, got {value}")
    if not tolerance > 0:
        raise MixiocError(f"tolerance must be positive, got {tolerance}")
    if not callable(state_reward) or (step is not None and not callable(step)):
        raise MixiocError("state_reward and step must be callables")
    step = _EulerStep(system, dt) if step is None else step
    _check_callables(state_reward, step, d_x, d_u)

    gamma = math.exp(-dt / system.tau)
    fine = tuple(int(n) for n in counts)
    grids = [fine]
    for _ in range(int(coarse_levels)):
        coarser = tuple((n + 1) // 2 for n in grids[0])
        if min(coarser) < _MIN_COARSE_COUNT:
            break
        grids.insert(0, coarser)
    solution = None
    for grid in grids:
        template = HJBSolution(
            values=jnp.zeros(grid, jnp.float32), iterations=jnp.asarray(0, jnp.int32),
            bellman_residual=jnp.asarray(jnp.inf, jnp.float32),
            lows=tuple(float(v) for v in lows), highs=tuple(float(v) for v in highs),
            counts=grid, periods=tuple(system.periods), step=step, state_reward=state_reward,
            control_cost=tuple(tuple(float(v) for v in row) for row in system.control_cost),
            control_low=tuple(float(v) for v in box_low),
            control_high=tuple(float(v) for v in box_high), control_levels=int(control_levels),
            refine_iterations=int(refine_iterations), dt=dt, gamma=gamma,
        )
        if solution is not None:
            # Policy iteration needs about as many steps as a swing-up has swings when started
            # from V = 0; started from the coarser solution it needs a handful.
            start = solution.value(template.grid_states()).reshape(grid)
            template = eqx.tree_at(lambda s: s.values, template, start)
        solution = _iterate(template, jnp.asarray(max_iterations, jnp.int32),
                            int(evaluation_sweeps), jnp.asarray(tolerance, jnp.float32),
                            int(batch_size))
    return solution


def _grid_argument(value, name: str, d_x: int) -> np.ndarray:
    array = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if array.shape != (d_x,):
        raise MixiocError(f"grid {name} must have one entry per state dimension ({d_x}), "
                          f"got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise MixiocError(f"grid {name} contains NaN or inf")
    return array


def _check_callables(state_reward, step, d_x: int, d_u: int) -> None:
    x = jax.ShapeDtypeStruct((d_x,), jnp.float32)
    u = jax.ShapeDtypeStruct((d_u,), jnp.float32)
    try:
        q_shape = jax.eval_shape(state_reward, x).shape
        step_shape = jax.eval_shape(step, x, u).shape
    except Exception as error:  # a user's function that fails to trace
        raise MixiocError(f"state_reward or step failed on a state ({d_x},) and control "
                          f"({d_u},): {type(error).__name__}: {error}") from None
    if q_shape != ():
        raise MixiocError(f"state_reward must return a scalar, got shape {q_shape}")
    if step_shape != (d_x,):
        raise MixiocError(f"step must return a state of shape ({d_x},), got {step_shape}")
