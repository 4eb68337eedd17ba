"""What every identification procedure shares: its error, its progress callback, and the
least-squares and sampling helpers the motor (seed 000 sec. 4.4), pendulum (sec. 4.5)
and Furuta (seed 001 ch. 4) procedures fit with.

Plain functions over arrays; no files, no rig.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import OptimizeResult

Progress = Callable[[str], None]
"""A callback told what a long procedure is doing (the CLI prints it on stderr)."""


class IdentificationError(ValueError):
    """The data cannot support the procedure; the message says what is missing."""


def least_squares_covariance(
    result: OptimizeResult, *, scale_by_residual: bool = True
) -> np.ndarray:
    """Covariance of a :func:`scipy.optimize.least_squares` solution.

    Parameters
    ----------
    result : OptimizeResult
        The solver's result (``jac`` and ``fun`` at the solution).
    scale_by_residual : bool
        Multiply by ``s^2 = |r|^2 / (m - n)``, the residual variance, as for residuals
        in data units. Off when the residuals are already divided by their 1-sigma.

    Returns
    -------
    numpy.ndarray, shape (n, n)
        ``s^2 (J^T J)^-1`` (pseudo-inverse where ``J`` is rank deficient).
    """
    jac = np.atleast_2d(result.jac)
    m, n = jac.shape
    cov = np.linalg.pinv(jac.T @ jac)
    if scale_by_residual:
        dof = max(m - n, 1)
        cov = cov * float(result.fun @ result.fun) / dof
    return cov


def linear_fit(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least-squares coefficients of ``X c = y`` by the normal equations.

    For the few well-scaled columns used here (sines, offsets, step shapes) the normal
    equations are accurate enough, and they need only matrix products: LAPACK's
    factorisations of tall matrices run many times slower on a shared machine, where
    their threads contend for the cores.
    """
    return np.linalg.solve(X.T @ X, X.T @ y)


def resolution(values: np.ndarray, default: float = 0.0) -> float:
    """The smallest step between distinct values (an encoder's count), or ``default``."""
    steps = np.diff(np.unique(values))
    steps = steps[steps > 0]
    return float(steps.min()) if steps.size else default


def sample_period(t: np.ndarray) -> float:
    """The sample period of a uniformly sampled record.

    Raises
    ------
    IdentificationError
        Fewer than three samples, or a step more than 1 % off the median (named with
        its time), or a time column that does not increase.
    """
    if t.size < 3:
        raise IdentificationError(f"need at least 3 samples, got {t.size}")
    steps = np.diff(t)
    dt = float(np.median(steps))
    if not dt > 0:
        raise IdentificationError("column 't' must increase")
    worst = int(np.argmax(np.abs(steps - dt)))
    if abs(steps[worst] - dt) > 0.01 * dt:
        raise IdentificationError(
            f"column 't' is not uniformly sampled: step {steps[worst]:.6g} s at "
            f"t = {t[worst]:.6g} s against the median {dt:.6g} s"
        )
    return dt
