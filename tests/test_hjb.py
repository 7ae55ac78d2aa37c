"""The grid HJB solver against known answers: the discrete-time discounted Riccati solution."""

import math
import os

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from mixioc.core.errors import MixiocError
from mixioc.core.hjb import HJBSolution, solve_hjb
from mixioc.core.lqr import discounted_lqr
from mixioc.core.system import ControlAffineSystem, linear_system

# A damped oscillator, wide bounds that never bind (|u| <= |K| |x| < 3 on the grid).
A = np.array([[0.0, 1.0], [-1.0, -1.0]])
B = np.array([[0.0], [1.0]])
Q = np.eye(2)
R = np.array([[1.0]])
TAU = 1.0
DT = 0.05


def state_reward(x):
    return -x @ jnp.asarray(Q, jnp.float32) @ x


def discrete_riccati(a, b, q, r, tau, dt):
    """V = -x^T P x, u = -K x for the Euler-discretised problem the solver solves:
    V(x) = max_u dt (-x^T Q x - 1/2 u^T R u) + gamma V(x + dt (A x + B u)).

    With gamma folded into sqrt(gamma) A_d, sqrt(gamma) B_d it is a standard DARE with stage
    cost x^T (dt Q) x + u^T (dt R / 2) u.
    """
    gamma = math.exp(-dt / tau)
    a_d, b_d = np.eye(len(a)) + dt * a, dt * b
    p = scipy.linalg.solve_discrete_are(math.sqrt(gamma) * a_d, math.sqrt(gamma) * b_d, dt * q,
                                        dt * r / 2)
    k = np.linalg.solve(dt * r / 2 + gamma * b_d.T @ p @ b_d, gamma * b_d.T @ p @ a_d)
    return p, k


def interior_points(d: int, half_width: float = 1.0, per_dim: int = 11) -> np.ndarray:
    axis = np.linspace(-half_width, half_width, per_dim)
    mesh = np.meshgrid(*([axis] * d), indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=-1).astype(np.float32)


def fitted_gain(solution: HJBSolution, points: np.ndarray) -> np.ndarray:
    controls = np.asarray(solution.policy(points))
    return -np.linalg.lstsq(points, controls, rcond=None)[0].T


@pytest.fixture(scope="module")
def oscillator():
    return linear_system(A, B, R, TAU, control_bounds=([-20.0], [20.0]))


def test_discrete_riccati_tends_to_the_continuous_one():
    # The solver's V is in eq. 1's units, so at small dt it is the continuous Riccati value.
    p, k = discrete_riccati(A, B, Q, R, TAU, 1e-4)
    p_c, k_c = discounted_lqr(A, B, Q, R, TAU)
    np.testing.assert_allclose(p, p_c, rtol=1e-3)
    np.testing.assert_allclose(k, k_c, rtol=1e-3)


@pytest.mark.slow
def test_value_converges_to_riccati_as_grid_refines(oscillator):
    p, k = discrete_riccati(A, B, Q, R, TAU, DT)
    points = interior_points(2)  # [-1, 1]^2 inside a [-3, 3]^2 grid: clamping never reached
    exact = -np.einsum("ni,ij,nj->n", points, p, points)
    errors, gains = [], []
    for count in (21, 41, 81):
        solution = solve_hjb(oscillator, state_reward, DT, [-3.0, -3.0], [3.0, 3.0],
                             [count, count], coarse_levels=0)
        errors.append(np.abs(np.asarray(solution.value(points)) - exact).max())
        gains.append(fitted_gain(solution, points))
    # Measured: errors 0.201, 0.072, 0.024 (about h^1.5); |V| up to 1.4 on the points.
    assert errors[0] > 2.0 * errors[1] > 4.0 * errors[2]
    assert errors[2] < 0.035
    # Measured at 81: K = [0.227, 0.677] against [0.228, 0.668].
    np.testing.assert_allclose(gains[2], k, rtol=0.03)


def test_coarse_to_fine_matches_a_direct_solve(oscillator):
    direct = solve_hjb(oscillator, state_reward, DT, [-3.0, -3.0], [3.0, 3.0], [41, 41],
                       coarse_levels=0)
    staged = solve_hjb(oscillator, state_reward, DT, [-3.0, -3.0], [3.0, 3.0], [41, 41])
    # Both stop at a Bellman residual bounding |V - V*| by 1e-3 max |V|.
    scale = float(jnp.abs(direct.values).max())
    assert float(jnp.abs(direct.values - staged.values).max()) < 2e-3 * scale


@pytest.mark.slow
def test_three_dimensional_lqr():
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, -2.0, -2.0]])
    b = np.array([[0.0], [0.0], [1.0]])
    system = linear_system(a, b, R, TAU, control_bounds=([-20.0], [20.0]))
    dt = 0.2  # a longer step: fewer interpolations per unit time on a coarse 3-D grid
    p, k = discrete_riccati(a, b, np.eye(3), R, TAU, dt)
    solution = solve_hjb(system, lambda x: -x @ x, dt, [-2.0] * 3, [2.0] * 3, [25] * 3)
    points = interior_points(3, 0.75, 5)
    exact = -np.einsum("ni,ij,nj->n", points, p, points)
    # Measured: error 0.083 with |V| up to 2.7 on the points; K = [0.016, 0.237, 0.446]
    # against [0.017, 0.234, 0.440].
    assert np.abs(np.asarray(solution.value(points)) - exact).max() < 0.12
    np.testing.assert_allclose(fitted_gain(solution, points), k, atol=0.02)


def hand_made_solution(values, lows, highs, periods):
    counts = values.shape
    return HJBSolution(
        values=jnp.asarray(values, jnp.float32), iterations=jnp.asarray(0),
        bellman_residual=jnp.asarray(0.0), lows=tuple(lows), highs=tuple(highs),
        counts=counts, periods=tuple(periods), step=lambda x, u: x, state_reward=lambda x: 0.0,
        control_cost=((1.0,),), control_low=(-1.0,), control_high=(1.0,), control_levels=3,
        refine_iterations=0, dt=0.1, gamma=0.9)


def test_interpolation_is_exact_for_bilinear_functions_and_clamps():
    lows, highs = (-1.0, 0.0), (1.0, 2.0)
    grid = hand_made_solution(np.zeros((5, 3)), lows, highs, (0.0, 0.0))
    x, y = np.meshgrid(*grid.axes, indexing="ij")

    def f(x, y):
        return 1.0 + 2.0 * x - 3.0 * y + 0.5 * x * y

    solution = hand_made_solution(f(x, y), lows, highs, (0.0, 0.0))
    points = np.array([[0.3, 1.7], [-0.9, 0.1], [1.0, 2.0], [-1.0, 0.0]], np.float32)
    np.testing.assert_allclose(solution.value(points), f(points[:, 0], points[:, 1]), atol=1e-5)
    # Outside the grid a non-periodic dimension takes its boundary value.
    outside = np.array([[5.0, 1.0], [0.5, -4.0]], np.float32)
    np.testing.assert_allclose(solution.value(outside), [f(1.0, 1.0), f(0.5, 0.0)], atol=1e-5)


def test_interpolation_wraps_periodic_dimensions():
    period = 2.0 * math.pi
    # Nodes at -pi + k pi / 2, k = 0..3; high = pi is the node at -pi again.
    values = np.array([[0.0], [1.0], [2.0], [3.0]]) * np.ones((1, 2))
    solution = hand_made_solution(values, (-math.pi, 0.0), (math.pi, 1.0), (period, 0.0))
    points = np.array([[0.75 * math.pi, 0.5],  # halfway from the last node (3) to -pi (0)
                       [0.75 * math.pi - 4 * math.pi, 0.5],  # two periods below it
                       [-0.75 * math.pi, 0.5]], np.float32)
    np.testing.assert_allclose(solution.value(points), [1.5, 1.5, 0.5], atol=1e-5)


@pytest.mark.slow
def test_policy_is_refined_below_the_level_spacing(oscillator):
    grid = ([-3.0, -3.0], [3.0, 3.0], [21, 21])
    points = interior_points(2, 0.5, 5)  # |u| < 0.6 here
    # 5 levels on [-20, 20] are 10 apart: unrefined, every control rounds to 0.
    quantised = solve_hjb(oscillator, state_reward, DT, *grid, control_levels=5,
                          refine_iterations=0, coarse_levels=0)
    np.testing.assert_array_equal(quantised.policy(points), 0.0)
    refined = solve_hjb(oscillator, state_reward, DT, *grid, control_levels=5,
                        refine_iterations=30, coarse_levels=0)
    fine = solve_hjb(oscillator, state_reward, DT, *grid, control_levels=81, coarse_levels=0)
    # Measured: they differ by at most 0.0021, against a level spacing of 10.
    np.testing.assert_allclose(refined.policy(points), fine.policy(points), atol=5e-3)


def test_save_load_round_trip_and_corrupt_file(oscillator, tmp_path):
    solution = solve_hjb(oscillator, state_reward, DT, [-3.0, -3.0], [3.0, 3.0], [21, 21])
    path = tmp_path / "cache" / "solution.npz"
    solution.save(path)
    assert os.listdir(path.parent) == ["solution.npz"]  # no temporary left behind
    loaded = HJBSolution.load(path, oscillator, state_reward)
    np.testing.assert_array_equal(loaded.values, solution.values)
    points = interior_points(2, 1.0, 4)
    np.testing.assert_allclose(loaded.policy(points), solution.policy(points), atol=1e-6)
    assert (loaded.counts, loaded.dt, loaded.gamma) == (solution.counts, solution.dt,
                                                        solution.gamma)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(MixiocError, match="corrupt"):
        HJBSolution.load(path, oscillator, state_reward)
    other = linear_system(A, B, 2.0 * R, TAU, control_bounds=([-20.0], [20.0]))
    solution.save(path)
    with pytest.raises(MixiocError, match="control cost"):
        HJBSolution.load(path, other, state_reward)


@pytest.mark.parametrize(
    ("lows", "highs", "counts", "match"),
    [
        ([-1.0, -1.0], [1.0, 1.0], [1, 5], "counts must be integers >= 2"),
        ([-1.0, -1.0], [1.0, 1.0], [5.5, 5], "counts must be integers >= 2"),
        ([-1.0, 1.0], [1.0, 1.0], [5, 5], "lows must be below highs"),
        ([-1.0], [1.0], [5], "one entry per state dimension"),
        ([-1.0, np.nan], [1.0, 1.0], [5, 5], "NaN"),
    ],
)
def test_bad_grid_is_refused(oscillator, lows, highs, counts, match):
    with pytest.raises(MixiocError, match=match):
        solve_hjb(oscillator, state_reward, DT, lows, highs, counts)


def test_unbounded_system_needs_a_control_box():
    system = linear_system(A, B, R, TAU)
    with pytest.raises(MixiocError, match="control_box"):
        solve_hjb(system, state_reward, DT, [-1.0, -1.0], [1.0, 1.0], [5, 5])


def test_periodic_dimension_needs_a_full_period():
    system = ControlAffineSystem(lambda x: 0.0 * x, lambda x: jnp.ones((1, 1)), [[1.0]], 1.0,
                                 ([-1.0], [1.0]), state_dim=1, periods=(2.0 * math.pi,))
    with pytest.raises(MixiocError, match="period"):
        solve_hjb(system, lambda x: -x[0] ** 2, DT, [-1.0], [1.0], [5])


def test_bad_callables_and_settings_are_refused(oscillator):
    grid = ([-1.0, -1.0], [1.0, 1.0], [5, 5])
    with pytest.raises(MixiocError, match="scalar"):
        solve_hjb(oscillator, lambda x: x, DT, *grid)
    with pytest.raises(MixiocError, match="step must return"):
        solve_hjb(oscillator, state_reward, DT, *grid, step=lambda x, u: x[:1])
    with pytest.raises(MixiocError, match="dt"):
        solve_hjb(oscillator, state_reward, -0.1, *grid)
    with pytest.raises(MixiocError, match="control_levels"):
        solve_hjb(oscillator, state_reward, DT, *grid, control_levels=1)


def test_value_and_policy_refuse_wrong_shapes():
    solution = hand_made_solution(np.zeros((3, 3)), (-1.0, -1.0), (1.0, 1.0), (0.0, 0.0))
    with pytest.raises(MixiocError, match=r"shape \(n, 2\)"):
        solution.value(np.zeros(2))
    with pytest.raises(MixiocError, match=r"shape \(n, 2\)"):
        solution.policy(np.zeros((4, 3)))
