"""Control-affine systems  x' = F(x) + G(x) u  with reward  q(x) - 1/2 u^T R u  (paper, Sec. III).

Everything downstream (the closed-form policy of eq. 5, the losses, the HJB solver) is written
against `AbstractSystem`, so a user's own system plugs in as a `ControlAffineSystem` by giving
two JAX-traceable functions and a control cost, and a learned one as a `LearnedSystem`.
"""

from __future__ import annotations

import abc
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.errors import MixiocError

Drift = Callable[[jax.Array], jax.Array]
"""F: state (d_x,) -> state derivative (d_x,)."""
ControlMatrix = Callable[[jax.Array], jax.Array]
"""G: state (d_x,) -> control matrix (d_x, d_u)."""


def _finite_array(name: str, value, ndim: int | None = None) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if ndim is not None and array.ndim != ndim:
        raise MixiocError(f"{name} must have {ndim} dimension(s), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise MixiocError(f"{name} contains NaN or inf")
    return array


def system_fields(control_cost, tau, control_bounds, state_dim, periods) -> dict:
    """The checked, hashable fields every system shares (see `AbstractSystem`)."""
    cost = _finite_array("control_cost R", control_cost)
    if cost.ndim == 0:
        cost = cost.reshape(1, 1)
    if cost.ndim != 2 or cost.shape[0] != cost.shape[1]:
        raise MixiocError(f"control_cost R must be a square (d_u, d_u) matrix, got {cost.shape}")
    if not np.allclose(cost, cost.T, rtol=1e-10, atol=1e-12):
        raise MixiocError("control_cost R must be symmetric")
    if np.linalg.eigvalsh(cost).min() <= 0:
        raise MixiocError("control_cost R must be positive definite")
    tau = float(tau)
    if not np.isfinite(tau) or tau <= 0:
        raise MixiocError(f"tau must be a positive finite number, got {tau}")
    if int(state_dim) < 1:
        raise MixiocError(f"state_dim must be at least 1, got {state_dim}")
    d_u = cost.shape[0]
    bounds = None
    if control_bounds is not None:
        if len(control_bounds) != 2:
            raise MixiocError("control_bounds must be None or a pair (low, high)")
        try:
            low = np.broadcast_to(_finite_array("control_bounds low", control_bounds[0]), (d_u,))
            high = np.broadcast_to(_finite_array("control_bounds high", control_bounds[1]),
                                   (d_u,))
        except ValueError as error:
            if isinstance(error, MixiocError):
                raise
            raise MixiocError(f"control_bounds must be two arrays of shape ({d_u},)") from None
        if not np.all(low < high):
            raise MixiocError("control_bounds must satisfy low < high in every dimension")
        if not np.allclose(cost, np.diag(np.diag(cost))):
            raise MixiocError(
                "control_bounds need a diagonal R: with a non-diagonal R the bounded optimum "
                "is a box QP, which mixioc does not solve"
            )
        bounds = (tuple(float(v) for v in low), tuple(float(v) for v in high))
    if periods is None:
        periods = (0.0,) * int(state_dim)
    periods = tuple(float(p) for p in periods)
    if len(periods) != int(state_dim) or any(p < 0 or not np.isfinite(p) for p in periods):
        raise MixiocError(f"periods must be {state_dim} non-negative numbers, got {periods}")
    return dict(_control_cost=tuple(tuple(float(v) for v in row) for row in cost), tau=tau,
                _control_bounds=bounds, state_dim=int(state_dim), periods=periods)


class AbstractSystem(eqx.Module):
    """A continuous-time control-affine system x' = F(x) + G(x) u with a control-quadratic
    reward q(x) - 1/2 u^T R u (paper, Sec. III).

    Everything downstream (the closed-form policy of eq. 5, the losses, the HJB solver, the
    model files) is written against this interface. Concrete systems are final:
    `ControlAffineSystem` (F and G given as functions) and
    `mixioc.core.dynamics.LearnedSystem` (F and G from a dynamic network).

    Attributes:
        tau: discount time constant of eq. 1 (reward weighted by exp(-t / tau)).
        state_dim: d_x.
        name: a key of `mixioc.SYSTEMS`, so that a saved model can rebuild its system.
        periods: per state dimension, its period (0 for none), e.g. 2 pi for an angle; used by
            the input normalisation and the HJB solver's grid.
    """

    # Stored as nested tuples: static fields must be hashable. Read them through the properties.
    _control_cost: tuple[tuple[float, ...], ...] = eqx.field(static=True)
    tau: float = eqx.field(static=True)
    _control_bounds: tuple[tuple[float, ...], tuple[float, ...]] | None = eqx.field(static=True)
    state_dim: int = eqx.field(static=True)
    name: str | None = eqx.field(static=True)
    periods: tuple[float, ...] = eqx.field(static=True)

    @abc.abstractmethod
    def drift(self, state: jax.Array) -> jax.Array:
        """F(x): state (d_x,) -> (d_x,)."""

    @abc.abstractmethod
    def control_matrix(self, state: jax.Array) -> jax.Array:
        """G(x): state (d_x,) -> (d_x, d_u)."""

    @property
    def control_cost(self) -> np.ndarray:
        """R, shape (d_u, d_u)."""
        return np.array(self._control_cost)

    @property
    def control_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(low, high), each shape (d_u,), or None."""
        if self._control_bounds is None:
            return None
        return np.array(self._control_bounds[0]), np.array(self._control_bounds[1])

    @property
    def control_cost_inverse(self) -> np.ndarray:
        """R^-1, shape (d_u, d_u); a constant, so per-state linear solves are never needed."""
        return np.linalg.inv(self.control_cost)

    @property
    def control_dim(self) -> int:
        """d_u."""
        return len(self._control_cost)

    @property
    def training_signature(self) -> tuple:
        """What a compiled fit reads of the system when G comes with the data: R, the bounds
        and d_x (see `mixioc.core.losses.Batch.columns`)."""
        return (self._control_cost, self._control_bounds, self.state_dim)

    @property
    def learned(self) -> bool:
        """Whether F and G are a dynamic network learned from data (`LearnedSystem`)."""
        return False

    @property
    def bounded(self) -> bool:
        return self._control_bounds is not None

    def check_shapes(self) -> None:
        """Trace F and G once on a state of shape (d_x,) and refuse wrong output shapes."""
        x = jax.ShapeDtypeStruct((self.state_dim,), jnp.float32)
        try:
            f_shape = jax.eval_shape(self.drift, x).shape
            g_shape = jax.eval_shape(self.control_matrix, x).shape
        except Exception as error:  # a user's function that fails to trace
            raise MixiocError(f"drift or control_matrix failed on a state of shape "
                              f"({self.state_dim},): {type(error).__name__}: {error}") from None
        if f_shape != (self.state_dim,):
            raise MixiocError(f"drift returns shape {f_shape}, expected ({self.state_dim},)")
        if g_shape != (self.state_dim, self.control_dim):
            raise MixiocError(
                f"control_matrix returns shape {g_shape}, expected (d_x, d_u) = "
                f"({self.state_dim}, {self.control_dim}); d_u comes from R"
            )

    # --- the closed form of eq. 5, written once for every system -------------------------------

    def raw_policy(self, value_gradient: jax.Array, state: jax.Array) -> jax.Array:
        """R^-1 G(x)^T grad V(x) for one state (eq. 5), ignoring bounds."""
        inverse = jnp.asarray(self.control_cost_inverse, value_gradient.dtype)
        return inverse @ (self.control_matrix(state).T @ value_gradient)

    def clip(self, control: jax.Array) -> jax.Array:
        """Project onto the control box (identity without bounds)."""
        if self._control_bounds is None:
            return control
        low, high = self.control_bounds
        return jnp.clip(control, low.astype(control.dtype), high.astype(control.dtype))

    def squash(self, control: jax.Array) -> jax.Array:
        """m + b tanh((phi - m) / b) per coordinate, with m the box's centre and b its half
        width: the maximiser of the barrier control cost's Hamiltonian (see
        `hamiltonian_control_part`). Identity without bounds."""
        if self._control_bounds is None:
            return control
        return squash_into(control, self.control_bounds)

    def bound(self, control: jax.Array, squashed: bool = False) -> jax.Array:
        """The admissible control of a raw policy R^-1 G^T grad V: clipped to the box (the
        quadratic cost's optimum), or with `squashed` the barrier cost's `squash`."""
        return self.squash(control) if squashed else self.clip(control)

    def hamiltonian_control_part(self, value_gradient: jax.Array, state: jax.Array,
                                 squashed: bool = False):
        """max over admissible u of  -c(u) + grad V^T G u, and the maximiser.

        With the quadratic cost c(u) = 1/2 u^T R u and no bounds this is
        1/2 grad V^T G R^-1 G^T grad V (the last term of eq. 6). With bounds and diagonal R the
        problem separates per coordinate, and the maximiser is the clipped closed form.

        With `squashed` (bounds and diagonal R) c is the barrier cost whose marginal cost is
        c_i'(u) = R_ii (m_i + b_i atanh((u - m_i) / b_i)), the box's centre m and half width
        b (`barrier_cost`). For a box centred on 0 it agrees with 1/2 u^T R u to second order
        at u = 0; its marginal grows without bound towards the box's faces (the cost itself stays
        finite there), and its maximiser is `squash` of the raw policy.
        """
        gtv = self.control_matrix(state).T @ value_gradient
        raw = self.raw_policy(value_gradient, state)
        control = self.bound(raw, squashed)
        if squashed and self.bounded:
            return gtv @ control - barrier_cost(self, control), control
        cost = jnp.asarray(self.control_cost, control.dtype)
        return -0.5 * control @ cost @ control + gtv @ control, control


def box_centre_half(bounds, dtype) -> tuple[jax.Array, jax.Array]:
    """A control box's centre m and half width b, each (d_u,)."""
    low, high = (jnp.asarray(b, dtype) for b in bounds)
    return 0.5 * (low + high), 0.5 * (high - low)


def squash_into(control: jax.Array, bounds) -> jax.Array:
    """m + b tanh((u - m) / b) per coordinate, for the box (low, high) of centre m, half
    width b."""
    centre, half = box_centre_half(bounds, control.dtype)
    return centre + half * jnp.tanh((control - centre) / half)


def negentropy(t):
    """h(t) = t atanh(t) + 1/2 log(1 - t^2) on [-1, 1] (t clipped to it), finite at the ends
    (h(+-1) = log 2): the antiderivative of atanh that the barrier cost is built from."""
    t = jnp.clip(t, -1.0, 1.0)
    return 0.5 * (jax.scipy.special.xlogy(1.0 + t, 1.0 + t)
                  + jax.scipy.special.xlogy(1.0 - t, 1.0 - t))


def barrier_cost(system: AbstractSystem, control: jax.Array) -> jax.Array:
    """The squashed policy's control cost c(u) for one control (d_u,), with c(0) = 0 (see
    `AbstractSystem.hamiltonian_control_part`): per coordinate
    R_ii (m u + b^2 (h((u - m) / b) - h(-m / b))), h the `negentropy`."""
    centre, half = box_centre_half(system.control_bounds, control.dtype)
    weight = jnp.diag(jnp.asarray(system.control_cost, control.dtype))
    per = centre * control + half**2 * (negentropy((control - centre) / half)
                                        - negentropy(-centre / half))
    return jnp.sum(weight * per)


class ControlAffineSystem(AbstractSystem):
    """A system whose F and G are given as JAX-traceable functions (final).

    Args:
        drift: F(x), state (d_x,) -> (d_x,).
        control_matrix: G(x), state (d_x,) -> (d_x, d_u).
        control_cost: R, shape (d_u, d_u), symmetric positive definite.
        tau: discount time constant of eq. 1.
        control_bounds: None, or (low, high), each shape (d_u,), low < high (needs a diagonal R).
        state_dim: d_x. F and G are traced once on a state of this shape to check their shapes.
        name: a key of `mixioc.SYSTEMS`, so that a saved model can rebuild its system.
        periods: per state dimension, its period (0 for none).
    """

    _drift: Drift = eqx.field(static=True)
    _control_matrix: ControlMatrix = eqx.field(static=True)

    def __init__(
        self,
        drift: Drift,
        control_matrix: ControlMatrix,
        control_cost,
        tau: float,
        control_bounds=None,
        *,
        state_dim: int,
        name: str | None = None,
        periods=None,
    ):
        if not callable(drift) or not callable(control_matrix):
            raise MixiocError("drift and control_matrix must be callables of one state (d_x,)")
        for field, value in system_fields(control_cost, tau, control_bounds, state_dim,
                                       periods).items():
            setattr(self, field, value)
        self.name = name
        self._drift = drift
        self._control_matrix = control_matrix
        self.check_shapes()

    def drift(self, state: jax.Array) -> jax.Array:
        return self._drift(state)

    def control_matrix(self, state: jax.Array) -> jax.Array:
        return self._control_matrix(state)


def linear_system(a, b, control_cost, tau: float, control_bounds=None,
                  name: str | None = None) -> ControlAffineSystem:
    """x' = A x + B u, with A (d_x, d_x) and B (d_x, d_u)."""
    a = _finite_array("A", a, ndim=2)
    b = _finite_array("B", b, ndim=2)
    if a.shape[0] != a.shape[1] or b.shape[0] != a.shape[0]:
        raise MixiocError(f"A must be (d_x, d_x) and B (d_x, d_u); got {a.shape} and {b.shape}")
    a32, b32 = a.astype(np.float32), b.astype(np.float32)

    def drift(x):
        return jnp.asarray(a32, x.dtype) @ x

    def control_matrix(x):
        return jnp.asarray(b32, x.dtype)

    return ControlAffineSystem(drift, control_matrix, control_cost, tau, control_bounds,
                               state_dim=a.shape[0], name=name)


class NominalSystem(AbstractSystem):
    """R, tau, the bounds and d_x with F = 0 and G = 0 (final): the system of a method that
    fits a policy directly (behaviour cloning) on a task whose dynamics are not known, which
    never reads F or G. A saved model rebuilds it from its file."""

    def __init__(self, state_dim: int, control_cost, tau: float, control_bounds=None, *,
                 name: str | None = None, periods=None):
        for field, value in system_fields(control_cost, tau, control_bounds, state_dim,
                                          periods or None).items():
            setattr(self, field, value)
        self.name = name

    def drift(self, state: jax.Array) -> jax.Array:
        return jnp.zeros_like(state)

    def control_matrix(self, state: jax.Array) -> jax.Array:
        return jnp.zeros((self.state_dim, self.control_dim), state.dtype)
