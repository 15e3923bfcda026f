"""The terminal gains and the closed loop, Section 4 of the paper.

- ``K_j`` by LQR on each virtual subsystem with ``(Q_Lj, R_Lj)``: ``Abar_Kj = Abar_j +
  Btilde_j K_j`` is Schur eq. (19) ``identity``, ``Abar_K = diag(Abar_Kj)`` eq. (20) ``KAK``.
- ``Phat`` solves the closed-loop Lyapunov equation eq. (22) ``ARECen``:
  ``Abar_K' Phat Abar_K + Qbar + K' R K = Phat``.
- :func:`subsystem_rows`: where each subsystem's states sit in ``xbar`` (the rows of its
  ``P_i`` in ``Pbar``).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.linalg import block_diag, solve_discrete_are, solve_discrete_lyapunov

from dnc_mpc_ros.arrays import frozen_array
from dnc_mpc_ros.core.model import DistributedProblem, check_symmetric_psd
from dnc_mpc_ros.core.transform import Reformulation
from dnc_mpc_ros.errors import ModelError


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Discrete LQR gain ``K`` for ``u = K x`` (note the sign: ``A + B K`` is Schur)."""
    X = solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)


def terminal_gains(reform: Reformulation, QL: Sequence, RL: Sequence) -> tuple[np.ndarray, ...]:
    """``K_j`` by LQR on each virtual subsystem ``(Abar_j, Btilde_j)`` with ``(Q_Lj, R_Lj)``.

    ``QL`` and ``RL`` hold one weight per virtual subsystem (``reform.M``): a matrix, or a
    scalar for that multiple of the identity. ModelError (a ValueError) naming ``Q_L`` or
    ``R_L`` when one is not a sequence of ``reform.M`` weights, or a weight has the wrong
    shape or definiteness."""
    for name, seq in (('Q_L', QL), ('R_L', RL)):
        try:
            count = len(seq)
        except TypeError as exc:
            raise ModelError(name, f'must be a sequence of {reform.M} weights, one per '
                                   f'virtual subsystem, got {type(seq).__name__}') from exc
        if count != reform.M:
            raise ModelError(name, f'needs one weight per virtual subsystem ({reform.M}), '
                                   f'got {count}')
    gains = []
    for j in range(reform.M):
        n_j, m_j = reform.Btilde[j].shape
        Q_L = np.atleast_2d(np.asarray(QL[j], dtype=float))
        R_L = np.atleast_2d(np.asarray(RL[j], dtype=float))
        if Q_L.shape == (1, 1) and n_j > 1:
            Q_L = Q_L.item() * np.eye(n_j)
        if R_L.shape == (1, 1) and m_j > 1:
            R_L = R_L.item() * np.eye(m_j)
        if Q_L.shape != (n_j, n_j):
            raise ModelError(f'Q_L[{j}]', f'expected shape {(n_j, n_j)}, got {Q_L.shape}')
        if R_L.shape != (m_j, m_j):
            raise ModelError(f'R_L[{j}]', f'expected shape {(m_j, m_j)}, got {R_L.shape}')
        check_symmetric_psd(Q_L, f'Q_L[{j}]', strict=False)
        check_symmetric_psd(R_L, f'R_L[{j}]', strict=True)
        gains.append(frozen_array(lqr_gain(reform.Abar[j], reform.Btilde[j], Q_L, R_L)))
    return tuple(gains)


def closed_loops(reform: Reformulation, K: Sequence[np.ndarray]) -> tuple[np.ndarray, ...]:
    """``Abar_Kj = Abar_j + Btilde_j K_j`` eq. (19) ``identity``."""
    return tuple(reform.Abar[j] + reform.Btilde[j] @ K[j] for j in range(reform.M))


def lyapunov_weight(reform: Reformulation, K: Sequence[np.ndarray]) -> np.ndarray:
    """``W = Qbar + K' R K`` with ``K = diag(K_j)``, ``R = diag(rho_j R_j)``."""
    Kd = block_diag(*K)
    Rd = block_diag(*reform.R)
    W = reform.Qbar + Kd.T @ Rd @ Kd
    return 0.5 * (W + W.T)


def lmi_scale(W: np.ndarray) -> float:
    """``max(1, max|eig(W)|)`` of ``W = Qbar + K'RK``: the scale the LMI's tolerance, margins
    and normalization are relative to."""
    return float(max(1.0, np.abs(np.linalg.eigvalsh(W)).max()))


def solve_phat(reform: Reformulation, K: Sequence[np.ndarray]) -> np.ndarray:
    """``Phat`` of eq. (22) ``ARECen``: ``Abar_K' Phat Abar_K + Qbar + K'RK = Phat``."""
    AK = block_diag(*closed_loops(reform, K))
    Phat = solve_discrete_lyapunov(AK.T, lyapunov_weight(reform, K))
    return 0.5 * (Phat + Phat.T)


def subsystem_rows(problem: DistributedProblem, reform: Reformulation) -> list[np.ndarray]:
    """For each subsystem ``i``: the indices of ``x_i`` inside ``xbar`` (``Pbar`` rows)."""
    offsets = np.concatenate([[0], np.cumsum(problem.n_sub)])
    inv = np.empty_like(reform.perm)
    inv[reform.perm] = np.arange(reform.perm.size)  # position of x[k] inside xbar
    return [inv[offsets[i]:offsets[i + 1]] for i in range(problem.M)]
