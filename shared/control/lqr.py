"""LQR design, continuous and digital, with the names control engineers know.

``lqr`` follows MATLAB's and python-control's ``lqr``; ``lqrd`` is MATLAB's ``lqrd``:
the continuous plant is discretised with a zero-order hold at the control period and
``control.dlqr`` solves the discrete Riccati equation (seed 000 sec. 5.1, eq. 5.1-5.2).
Gains are for ``u = -K (x - x_ref)``: python-control's convention, which is also the
one the numbers of seed 001 eq. 5.15 follow (seed errata).

python-control is imported lazily, and only when a Riccati equation is solved: its import
(scipy.signal, whose import parses some 800 docstrings, and matplotlib) takes 0.6 s of
CPU here, half of the loop process's start, paid again at every restart of a service that
designs its gains. So each solution is also kept on disk (:func:`cache_directory`), keyed
by its exact inputs and the solvers' versions, and a later design with the same inputs
takes python-control's own gain from there. A kept solution is used only if its inputs
are the same bit for bit and it still checks out: the Riccati equation's residual for
these matrices is at rounding level, the gain is the one the solution gives, and the
closed loop is stable (the stabilising solution is unique). Anything else, or a file
that does not read, is solved again and written anew. Delete the directory at will.
"""

from __future__ import annotations

import functools
import hashlib
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pendulab.common.fileio import atomic_open
from pendulab.plant.linearize import LinearModel, sort_eigenvalues

#: Environment variable naming the directory for kept Riccati solutions; set empty to
#: keep none. Unset: ``$XDG_CACHE_HOME/pendulab/lqr`` (``~/.cache/pendulab/lqr``).
CACHE_ENV = "PENDULAB_CACHE_DIR"
#: A kept solution's Riccati residual, relative to the size of its terms, must be below
#: this (the solver's own are 4e-15 to 7e-13 on the shipped designs).
CACHE_RESIDUAL_TOLERANCE = 1e-8


@dataclass(frozen=True)
class LqrDesign:
    """A designed gain and what it does to the linear model.

    Attributes
    ----------
    K : numpy.ndarray, shape (m, n)
        Gain for ``u = -K (x - x_ref)``.
    closed_loop_eigenvalues : numpy.ndarray
        Continuous-time eigenvalues of ``A - B K``; for a digital design, the
        discrete eigenvalues mapped back with ``log(z) / T``.
    dt : float or None
        Control period of a digital design; ``None`` for a continuous one.
    Q, R : numpy.ndarray
        The weights used.
    """

    K: np.ndarray
    closed_loop_eigenvalues: np.ndarray
    dt: float | None
    Q: np.ndarray
    R: np.ndarray

    @property
    def discrete_eigenvalues(self) -> np.ndarray | None:
        """Eigenvalues ``z`` of the discrete closed loop (digital designs only)."""
        if self.dt is None:
            return None
        return sort_eigenvalues(np.exp(self.closed_loop_eigenvalues * self.dt))


def _weights(Q: np.ndarray, R: np.ndarray | float, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    if Q.shape == (1, n):
        Q = np.diag(Q[0])
    R = np.atleast_2d(np.asarray(R, dtype=float))
    if R.shape == (1, m) and m > 1:
        R = np.diag(R[0])
    if Q.shape != (n, n):
        raise ValueError(f"Q must be {n}x{n} (or a diagonal of length {n}), got {Q.shape}")
    if R.shape != (m, m):
        raise ValueError(f"R must be {m}x{m} (or a diagonal of length {m}), got {R.shape}")
    return Q, R


def lqr(model: LinearModel, Q: np.ndarray, R: np.ndarray | float) -> LqrDesign:
    """Continuous-time LQR, as MATLAB's ``lqr`` (seed 001 eq. 5.6-5.11).

    Parameters
    ----------
    model : LinearModel
    Q : array_like
        State weight, ``n x n`` or its diagonal.
    R : array_like or float
        Input weight, ``m x m``, its diagonal, or a scalar for one input.

    Returns
    -------
    LqrDesign
    """
    n, m = model.B.shape
    Qm, Rm = _weights(Q, R, n, m)
    K = _riccati_gain("lqr", model.A, model.B, Qm, Rm)
    cl = sort_eigenvalues(np.linalg.eigvals(model.A - model.B @ K))
    return LqrDesign(K, cl, None, Qm, Rm)


def discretize(model: LinearModel, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation ``(Ad, Bd)`` at period ``dt`` (matrix exponential)."""
    from scipy.linalg import expm

    n, m = model.B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = model.A
    M[:n, n:] = model.B
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


def lqrd(model: LinearModel, Q: np.ndarray, R: np.ndarray | float, dt: float) -> LqrDesign:
    """Digital LQR at control period ``dt``: ZOH plant and ``control.dlqr`` (MATLAB ``lqrd``).

    Parameters
    ----------
    model : LinearModel
    Q, R : array_like
        Weights of the discrete cost of seed 000 eq. 5.2.
    dt : float
        Control period [s].

    Returns
    -------
    LqrDesign
        ``closed_loop_eigenvalues`` are ``log(z) / dt`` of the discrete closed loop,
        comparable with continuous eigenvalues (Tables 5.2.3 and 5.2.5).
    """
    if not dt > 0:
        raise ValueError(f"control period must be positive, got {dt}")
    n, m = model.B.shape
    Qm, Rm = _weights(Q, R, n, m)
    Ad, Bd = discretize(model, dt)
    K = _riccati_gain("dlqr", Ad, Bd, Qm, Rm)
    z = np.linalg.eigvals(Ad - Bd @ K)
    cl = sort_eigenvalues(np.log(z.astype(complex)) / dt)
    return LqrDesign(K, cl, dt, Qm, Rm)


# ------------------------------------------------------------------ kept solutions


def cache_directory() -> Path | None:
    """Where solved Riccati equations are kept (:data:`CACHE_ENV`); ``None``: nowhere."""
    named = os.environ.get(CACHE_ENV)
    if named is not None:
        return Path(named) if named else None
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pendulab" / "lqr"


@functools.cache
def _solver_versions() -> str:
    """python-control's and scipy's versions, read without importing them."""
    from importlib import metadata

    found = []
    for name in ("control", "scipy"):
        try:
            found.append(f"{name}={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            found.append(f"{name}=?")
    return ",".join(found)


def _solution_key(kind: str, *matrices: np.ndarray) -> str:
    digest = hashlib.sha256(f"{kind};{_solver_versions()}".encode())
    for a in matrices:
        digest.update(repr(a.shape).encode())
        digest.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return digest.hexdigest()


def riccati_check(
    kind: str, A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, K: np.ndarray,
    P: np.ndarray,
) -> str | None:  # fmt: skip
    """Why ``(K, P)`` is not the LQR solution of ``(A, B, Q, R)``; ``None`` if it is.

    ``kind`` ``"dlqr"``: ``P`` solves the discrete Riccati equation (seed 000 eq. 5.2)
    ``A' P A - P - A' P B G + Q = 0`` with ``G = (R + B' P B)^-1 B' P A``, ``K`` is
    ``G`` and ``A - B K`` has its eigenvalues inside the unit circle. ``"lqr"``:
    ``A' P + P A - P B G + Q = 0`` with ``G = R^-1 B' P`` (seed 001 eq. 5.9-5.11),
    ``K`` is ``G`` and ``A - B K`` is Hurwitz.
    """
    if K.shape != (B.shape[1], A.shape[0]) or P.shape != A.shape:
        return "shapes"
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(P))):
        return "not finite"
    if kind == "dlqr":
        gain = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        terms = (A.T @ P @ A, P, A.T @ P @ B @ gain, Q)
        residual = terms[0] - terms[1] - terms[2] + terms[3]
        eigenvalues = np.abs(np.linalg.eigvals(A - B @ K))
        stable = bool(eigenvalues.max() < 1.0)
    else:
        gain = np.linalg.solve(R, B.T @ P)
        terms = (A.T @ P, P @ A, P @ B @ gain, Q)
        residual = terms[0] + terms[1] - terms[2] + terms[3]
        stable = bool(np.linalg.eigvals(A - B @ K).real.max() < 0.0)
    scale = max(max(float(np.abs(t).max()) for t in terms), 1e-300)
    if float(np.abs(residual).max()) > CACHE_RESIDUAL_TOLERANCE * scale:
        return "Riccati residual"
    if not np.allclose(gain, K, rtol=CACHE_RESIDUAL_TOLERANCE, atol=0.0):
        return "gain"
    if not stable:
        return "closed loop not stable"
    return None


def _riccati_gain(
    kind: str, A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> np.ndarray:
    """python-control's ``lqr`` or ``dlqr`` gain for these matrices, kept or solved."""
    directory = cache_directory()
    path = None
    if directory is not None:
        path = directory / f"{kind}-{_solution_key(kind, A, B, Q, R)}.npz"
        kept = _read_kept(path, kind, A, B, Q, R)
        if kept is not None:
            return kept
    import control

    solve = control.dlqr if kind == "dlqr" else control.lqr
    K, P, _ = solve(A, B, Q, R)
    K, P = np.asarray(K, dtype=float), np.asarray(P, dtype=float)
    if path is not None:
        _keep(path, A=A, B=B, Q=Q, R=R, K=K, P=P)
    return K


def _read_kept(
    path: Path, kind: str, A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> np.ndarray | None:
    try:
        with np.load(path, allow_pickle=False) as kept:
            arrays = {name: kept[name] for name in ("A", "B", "Q", "R", "K", "P")}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # absent or unreadable
        return None
    inputs = {"A": A, "B": B, "Q": Q, "R": R}
    if any(
        arrays[n].shape != np.shape(a) or not np.array_equal(arrays[n], a)
        for n, a in inputs.items()
    ):
        return None
    if riccati_check(kind, A, B, Q, R, arrays["K"], arrays["P"]) is not None:
        return None
    return arrays["K"]


def _keep(path: Path, **arrays: np.ndarray) -> None:
    """Write whole or not at all (:func:`pendulab.common.fileio.atomic_open`); a directory
    that cannot be written only means the next start solves again."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(path, "wb") as f:
            np.savez(f, **arrays)
    except OSError:
        pass
