"""Known answers: the discounted linear-quadratic problem, solved by the Riccati equation.

For x' = A x + B u and reward -x^T Q x - 1/2 u^T R u discounted by exp(-t / tau), the value is
V(x) = -x^T P x with P solving

    (A - I / (2 tau))^T P + P (A - I / (2 tau)) - 2 P B R^-1 B^T P + Q = 0,

and the optimal policy (eq. 5 with grad V = -2 P x) is u = -K x with K = 2 R^-1 B^T P.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from mixioc.core.errors import MixiocError


def discounted_lqr(a, b, q, r, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Return (P, K): V(x) = -x^T P x and the optimal gain u = -K x."""
    a, b, q, r = (np.atleast_2d(np.asarray(m, dtype=np.float64)) for m in (a, b, q, r))
    shifted = a - np.eye(a.shape[0]) / (2.0 * tau)
    # The standard CARE  A'P + PA - P B Rc^-1 B'P + Q = 0  with Rc = R / 2.
    try:
        p = scipy.linalg.solve_continuous_are(shifted, b, q, r / 2.0)
    except (np.linalg.LinAlgError, ValueError) as error:
        raise MixiocError(f"the Riccati equation has no stabilising solution: {error}") from None
    p = 0.5 * (p + p.T)
    gain = 2.0 * np.linalg.solve(r, b.T @ p)
    return p, gain
