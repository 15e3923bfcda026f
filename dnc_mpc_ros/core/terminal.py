"""Terminal ingredients and the stability condition, Section 4 of the paper.

- ``K_j`` by LQR on each virtual subsystem with ``(Q_Lj, R_Lj)``: ``Abar_Kj = Abar_j +
  Btilde_j K_j`` is Schur ``(identity)``, ``Abar_K = diag(Abar_Kj)`` ``(KAK)``.
- ``Phat`` solves the closed-loop Lyapunov equation ``(ARECen)``:
  ``Abar_K' Phat Abar_K + Qbar + K' R K = Phat``.
- ``P_i > 0`` must satisfy ``(requirement1)``: ``Abar_K'(Pbar - Phat)Abar_K <= Pbar - Phat``,
  i.e. the structured LMI ``L(P) = Abar_K' Pbar Abar_K - Pbar + Qbar + K' R K <= 0`` with
  ``Pbar = T' diag(rho_i P_i) T`` (DESIGN section 3). Two routes: an SDP (cvxpy + Clarabel)
  and Corollary 1's diagonal dominance, an LP (scipy ``linprog``).

Every design carries a :class:`Certificate` computed independently in numpy; a design whose
certificate fails is refused with :class:`~dnc_mpc_ros.core.errors.DesignError`.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import scipy.sparse as sp
from scipy.linalg import block_diag, solve_discrete_are, solve_discrete_lyapunov
from scipy.optimize import linprog

from .errors import DesignError, ModelError
from .model import DistributedProblem, _frozen, check_symmetric_psd
from .transform import Reformulation

#: A design passes when the LMI's largest eigenvalue is at most this (relative to the scale
#: of ``Qbar + K'RK``), and every ``P_i``'s smallest eigenvalue is positive.
CERTIFICATE_RTOL = 1e-9


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Discrete LQR gain ``K`` for ``u = K x`` (note the sign: ``A + B K`` is Schur)."""
    X = solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)


@dataclass(frozen=True)
class Certificate:
    """Independent numpy check of ``(requirement1)`` and ``P_i > 0``.

    Attributes:
        lmi_max_eig: largest eigenvalue of ``Abar_K' Pbar Abar_K - Pbar + Qbar + K'RK``.
        lmi_scale: ``max|eig(Qbar + K'RK)|``, the scale the tolerance is relative to.
        P_min_eig: smallest eigenvalue of each ``P_i``.
        closed_loop_radius: spectral radius of each ``Abar_Kj``.
    """

    lmi_max_eig: float
    lmi_scale: float
    P_min_eig: tuple[float, ...]
    closed_loop_radius: tuple[float, ...]

    @property
    def lmi_ok(self) -> bool:
        return self.lmi_max_eig <= CERTIFICATE_RTOL * self.lmi_scale

    @property
    def P_ok(self) -> bool:
        return min(self.P_min_eig) > 0.0

    @property
    def schur_ok(self) -> bool:
        return max(self.closed_loop_radius) < 1.0

    @property
    def ok(self) -> bool:
        return self.lmi_ok and self.P_ok and self.schur_ok

    def to_dict(self) -> dict:
        return {'lmi_max_eig': self.lmi_max_eig, 'lmi_scale': self.lmi_scale,
                'P_min_eig': list(self.P_min_eig),
                'closed_loop_radius': list(self.closed_loop_radius),
                'lmi_ok': self.lmi_ok, 'P_ok': self.P_ok, 'schur_ok': self.schur_ok,
                'ok': self.ok}


@dataclass(frozen=True)
class TerminalDesign:
    """Terminal gains and weights with their certificate.

    Attributes:
        K: ``(K_1, .., K_M)`` ``(identity)``.
        P: ``(P_1, .., P_M)``, local terminal weights of ``(localcost)``.
        Pbar: ``T' diag(rho_i P_i) T``.
        Phat: the solution of ``(ARECen)``.
        certificate: the independent check.
        method: ``'lmi'`` or ``'dd'`` (Corollary 1), and its objective.
    """

    K: tuple[np.ndarray, ...]
    P: tuple[np.ndarray, ...]
    Pbar: np.ndarray
    Phat: np.ndarray
    certificate: Certificate
    method: str
    info: dict = field(default_factory=dict)

    def closed_loop(self, reform: Reformulation) -> tuple[np.ndarray, ...]:
        """``(Abar_K1, .., Abar_KM)``."""
        return closed_loops(reform, self.K)


def terminal_gains(reform: Reformulation, QL: Sequence, RL: Sequence) -> tuple[np.ndarray, ...]:
    """``K_j`` by LQR on each virtual subsystem ``(Abar_j, Btilde_j)`` with ``(Q_Lj, R_Lj)``."""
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
        gains.append(_frozen(lqr_gain(reform.Abar[j], reform.Btilde[j], Q_L, R_L)))
    return tuple(gains)


def closed_loops(reform: Reformulation, K: Sequence[np.ndarray]) -> tuple[np.ndarray, ...]:
    """``Abar_Kj = Abar_j + Btilde_j K_j`` ``(identity)``."""
    return tuple(reform.Abar[j] + reform.Btilde[j] @ K[j] for j in range(reform.M))


def lyapunov_weight(reform: Reformulation, K: Sequence[np.ndarray]) -> np.ndarray:
    """``W = Qbar + K' R K`` with ``K = diag(K_j)``, ``R = diag(rho_j R_j)``."""
    Kd = block_diag(*K)
    Rd = block_diag(*reform.R)
    W = reform.Qbar + Kd.T @ Rd @ Kd
    return 0.5 * (W + W.T)


def solve_phat(reform: Reformulation, K: Sequence[np.ndarray]) -> np.ndarray:
    """``Phat`` of ``(ARECen)``: ``Abar_K' Phat Abar_K + Qbar + K'RK = Phat``."""
    AK = block_diag(*closed_loops(reform, K))
    Phat = solve_discrete_lyapunov(AK.T, lyapunov_weight(reform, K))
    return 0.5 * (Phat + Phat.T)


def lmi_matrix(reform: Reformulation, K: Sequence[np.ndarray], Pbar: np.ndarray) -> np.ndarray:
    """``Abar_K' Pbar Abar_K - Pbar + Qbar + K'RK``; ``(requirement1)`` iff this is ``<= 0``."""
    AK = block_diag(*closed_loops(reform, K))
    L = AK.T @ Pbar @ AK - Pbar + lyapunov_weight(reform, K)
    return 0.5 * (L + L.T)


def certify(problem: DistributedProblem, reform: Reformulation, K: Sequence[np.ndarray],
            P: Sequence[np.ndarray]) -> Certificate:
    """Compute the certificate of a design in plain numpy (independent of any solver)."""
    Pbar = reform.Pbar(problem, list(P))
    L = lmi_matrix(reform, K, Pbar)
    W = lyapunov_weight(reform, K)
    return Certificate(
        lmi_max_eig=float(np.linalg.eigvalsh(L).max()),
        lmi_scale=float(max(1.0, np.abs(np.linalg.eigvalsh(W)).max())),
        P_min_eig=tuple(float(np.linalg.eigvalsh(0.5 * (p + p.T)).min()) for p in P),
        closed_loop_radius=tuple(float(np.abs(np.linalg.eigvals(a)).max())
                                 for a in closed_loops(reform, K)))


def _subsystem_Pbar_maps(problem: DistributedProblem, reform: Reformulation):
    """For each subsystem ``i``: the indices of ``x_i`` inside ``xbar`` (``Pbar`` rows)."""
    offsets = np.concatenate([[0], np.cumsum(problem.n_sub)])
    inv = np.empty_like(reform.perm)
    inv[reform.perm] = np.arange(reform.perm.size)  # position of x[k] inside xbar
    return [inv[offsets[i]:offsets[i + 1]] for i in range(problem.M)]


def design_lmi(problem: DistributedProblem, reform: Reformulation, K: Sequence[np.ndarray],
               objective: str = 'closest', margin: float = 1e-7) -> TerminalDesign:
    """``P_i > 0`` satisfying ``(requirement1)`` as a structured LMI, by SDP (cvxpy + Clarabel).

    Args:
        objective: ``'closest'`` minimizes ``||Pbar - Phat||_F``; ``'min_trace'`` minimizes
            ``trace(Pbar)``.
        margin: the LMI is imposed as ``<= -margin * scale * I`` and ``P_i >= margin * scale * I``
            so that solver tolerances cannot push the certificate over zero.
    """
    import cvxpy as cp

    if objective not in ('closest', 'min_trace'):
        raise ModelError('objective', f"must be 'closest' or 'min_trace', got {objective!r}")
    Phat = solve_phat(reform, K)
    W = lyapunov_weight(reform, K)
    scale = float(max(1.0, np.abs(np.linalg.eigvalsh(W)).max()))
    AK = block_diag(*closed_loops(reform, K))
    nh = reform.T.shape[0]
    idx = _subsystem_Pbar_maps(problem, reform)
    Pvars = [cp.Variable((len(ix), len(ix)), symmetric=True) for ix in idx]
    # Pbar = sum_i rho_i S_i' P_i S_i with S_i selecting x_i's rows of xbar
    Pbar = 0
    for i, ix in enumerate(idx):
        S = np.zeros((len(ix), nh))
        S[np.arange(len(ix)), ix] = 1.0
        Pbar = Pbar + problem.rho[i] * (S.T @ Pvars[i] @ S)
    L = AK.T @ Pbar @ AK - Pbar + W
    cons = [0.5 * (L + L.T) << -margin * scale * np.eye(nh)]
    cons += [p >> margin * scale * np.eye(p.shape[0]) for p in Pvars]
    if objective == 'closest':
        obj = cp.Minimize(cp.norm(Pbar - Phat, 'fro'))
    else:
        obj = cp.Minimize(cp.trace(Pbar))
    prob = cp.Problem(obj, cons)
    try:
        with warnings.catch_warnings():
            # 'optimal_inaccurate' is reported in info; the numpy certificate decides.
            warnings.simplefilter('ignore', UserWarning)
            prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise DesignError(f'LMI (requirement1): solver failed: {exc}') from exc
    if prob.status not in ('optimal', 'optimal_inaccurate') or Pvars[0].value is None:
        raise DesignError(f'LMI (requirement1) is {prob.status}: no structured P_i satisfies it '
                          'for these weights and gains')
    P = tuple(_frozen(0.5 * (p.value + p.value.T)) for p in Pvars)
    return _finish(problem, reform, K, P, Phat, f'lmi/{objective}',
                   {'solver_status': prob.status, 'objective_value': float(prob.value)})


def design_diagonal_dominance(problem: DistributedProblem, reform: Reformulation,
                              K: Sequence[np.ndarray], margin: float = 1e-6) -> TerminalDesign:
    """Corollary 1 as an LP (scipy ``linprog``, HiGHS), minimizing ``trace(Pbar)``.

    Imposes ``D = Pbar - Phat - Abar_K'(Pbar - Phat)Abar_K`` diagonally dominant with
    nonnegative diagonal (so ``(requirement1)`` holds), and each ``P_i`` diagonally dominant
    with diagonal ``>= margin`` (a sufficient LP condition for ``P_i > 0``). Both are linear
    in the entries of ``P_i`` with auxiliaries ``t >= |offdiag|``.
    """
    Phat = solve_phat(reform, K)
    AK = block_diag(*closed_loops(reform, K))
    nh = reform.T.shape[0]
    idx = _subsystem_Pbar_maps(problem, reform)
    # decision variables: upper-triangular entries of every P_i
    var_i, var_r, var_c = [], [], []
    for i, ix in enumerate(idx):
        for r in range(len(ix)):
            for c in range(r, len(ix)):
                var_i.append(i)
                var_r.append(r)
                var_c.append(c)
    nv = len(var_i)
    # D(p) = D0 + sum_k p_k G_k, with G_k = E_k - AK' E_k AK, E_k the Pbar of basis k
    tri = np.triu_indices(nh)
    Gcols = np.empty((tri[0].size, nv))
    trace_cost = np.empty(nv)
    for k in range(nv):
        i, r, c = var_i[k], var_r[k], var_c[k]
        E = np.zeros((nh, nh))
        a, b = idx[i][r], idx[i][c]
        E[a, b] += problem.rho[i]
        if a != b:
            E[b, a] += problem.rho[i]
        G = E - AK.T @ E @ AK
        Gcols[:, k] = G[tri]
        trace_cost[k] = np.trace(E)
    D0 = -(Phat - AK.T @ Phat @ AK)
    d0 = D0[tri]
    diag_mask = tri[0] == tri[1]
    off = np.flatnonzero(~diag_mask)
    # auxiliaries: t_e >= |D_e| for each off-diagonal entry e of D
    n_t = off.size
    rows, rhs = [], []
    # +-(d0 + G p)_e - t_e <= 0  ->  +-G_e p - t_e <= -+d0_e
    A1 = np.hstack([Gcols[off], -np.eye(n_t)])
    A2 = np.hstack([-Gcols[off], -np.eye(n_t)])
    rows += [A1, A2]
    rhs += [-d0[off], d0[off]]
    # diagonal dominance: sum_{c != r} t_rc - D_rr <= 0
    pos_of = {(int(a), int(b)): e for e, (a, b) in enumerate(zip(tri[0][off], tri[1][off]))}
    diag_pos = np.flatnonzero(diag_mask)
    A3 = np.zeros((nh, nv + n_t))
    b3 = np.zeros(nh)
    for rr, e_d in enumerate(diag_pos):
        r = int(tri[0][e_d])
        A3[rr, :nv] = -Gcols[e_d]
        b3[rr] = d0[e_d]
        for c in range(nh):
            if c != r:
                A3[rr, nv + pos_of[(min(r, c), max(r, c))]] = 1.0
    rows.append(A3)
    rhs.append(b3)
    # each P_i diagonally dominant with diagonal >= margin: |P_rc| <= s_rc, sum s - P_rr <= -m
    n_s = sum(1 for k in range(nv) if var_r[k] != var_c[k])
    A_all = np.vstack(rows)
    A_all = np.hstack([A_all, np.zeros((A_all.shape[0], n_s))])
    b_all = np.concatenate(rhs)
    s_index = {}
    s_rows, s_rhs = [], []
    s_pos = nv + n_t
    for k in range(nv):
        if var_r[k] != var_c[k]:
            s_index[k] = s_pos
            for sign in (1.0, -1.0):
                row = np.zeros(nv + n_t + n_s)
                row[k] = sign
                row[s_pos] = -1.0
                s_rows.append(row)
                s_rhs.append(0.0)
            s_pos += 1
    diag_var = {(var_i[k], var_r[k]): k for k in range(nv) if var_r[k] == var_c[k]}
    for i, ix in enumerate(idx):
        for r in range(len(ix)):
            row = np.zeros(nv + n_t + n_s)
            row[diag_var[(i, r)]] = -1.0
            for k, sp_k in s_index.items():
                if var_i[k] == i and (var_r[k] == r or var_c[k] == r):
                    row[sp_k] = 1.0
            s_rows.append(row)
            s_rhs.append(-margin)
    A_ub = sp.csr_matrix(np.vstack([A_all] + ([np.array(s_rows)] if s_rows else [])))
    b_ub = np.concatenate([b_all, np.array(s_rhs)])
    cost = np.concatenate([trace_cost, np.zeros(n_t + n_s)])
    bounds = [(None, None)] * nv + [(0, None)] * (n_t + n_s)
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method='highs')
    if res.status != 0:
        raise DesignError(f'Corollary 1 LP: {res.message} (no diagonally dominant design for '
                          'these weights and gains)')
    p = res.x[:nv]
    P = [np.zeros((len(ix), len(ix))) for ix in idx]
    for k in range(nv):
        i, r, c = var_i[k], var_r[k], var_c[k]
        P[i][r, c] = p[k]
        P[i][c, r] = p[k]
    return _finish(problem, reform, K, tuple(_frozen(x) for x in P), Phat, 'dd/min_trace',
                   {'solver_status': res.message, 'objective_value': float(res.fun)})


def _finish(problem, reform, K, P, Phat, method, info) -> TerminalDesign:
    cert = certify(problem, reform, K, P)
    if not cert.ok:
        raise DesignError(f'{method}: certificate failed: {cert.to_dict()}')
    return TerminalDesign(K=tuple(K), P=P, Pbar=_frozen(reform.Pbar(problem, list(P))),
                          Phat=_frozen(Phat), certificate=cert, method=method, info=info)


def design_terminal(problem: DistributedProblem, reform: Reformulation, QL: Sequence,
                    RL: Sequence, method: str = 'lmi', objective: str = 'closest'
                    ) -> TerminalDesign:
    """Gains by LQR ``(identity)``, then ``P_i`` by ``method`` (``'lmi'`` or ``'dd'``)."""
    K = terminal_gains(reform, QL, RL)
    if method == 'lmi':
        return design_lmi(problem, reform, K, objective=objective)
    if method == 'dd':
        return design_diagonal_dominance(problem, reform, K)
    raise ModelError('method', f"must be 'lmi' or 'dd', got {method!r}")


def design_from_P(problem: DistributedProblem, reform: Reformulation, K: Sequence[np.ndarray],
                  P: Sequence[np.ndarray], method: str = 'given') -> TerminalDesign:
    """Wrap given ``P_i`` (e.g. read from JSON) in a certified design, refusing a failed one."""
    P_ = tuple(_frozen(np.asarray(p, dtype=float)) for p in P)
    return _finish(problem, reform, tuple(_frozen(np.asarray(k)) for k in K), P_,
                   solve_phat(reform, K), method, {})
