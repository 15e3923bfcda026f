"""The QP solvers behind :mod:`.solvers`: set up once, per sample only vectors.

Every condensed QP of the core has the same shape,

    min 0.5 x' P x + q' x   s.t.   lb <= x <= ub,   Ht x <= ht,

with ``P``, ``Ht``, ``lb``, ``ub`` constant and ``q``, ``ht`` changing per sample. A backend
is built once from the constant data and solved with ``solve(q, ht)``, which returns
``(x or None, status, iterations)``; ``x`` is None whenever the backend did not report an
optimal solution (or reported one with non-finite entries), so a failure is never passed on
as solved: the caller takes its fallback path and the status says why.

- :class:`DAQPBackend`: DAQP (Arnstrom, Bemporad, Axehill), a dual active-set solver for
  small dense QPs as in MPC. Exact up to rounding once the active set is found; hot-started
  from the previous sample's active set.
- :class:`OSQPBackend`: OSQP (ADMM), sparse; suits large sparse problems.

``SolverSettings.qp_backend`` chooses (see :func:`make_backend`).
"""
from __future__ import annotations

from enum import IntEnum

import numpy as np
import scipy.sparse as sp

from dnc_mpc_ros.errors import SolverError

#: Status of an optimal solve, the same string for every backend.
SOLVED = 'solved'


class DaqpExit(IntEnum):
    """DAQP's exit flags (``include/constants.h`` of DAQP; its Python module has no enum).
    Anything but ``SOLVED`` is a failure here."""

    SOLVED = 1
    SOFT_OPTIMAL = 2
    PRIMAL_INFEASIBLE = -1
    CYCLING = -2
    UNBOUNDED = -3
    ITERATION_LIMIT = -4
    NONCONVEX = -5
    OVERDETERMINED_INITIAL_ACTIVE_SET = -6

    @property
    def text(self) -> str:
        """The status as this package reports it: ``'solved'``, ``'primal infeasible'``..."""
        return self.name.lower().replace('_', ' ')


#: DAQP's exit flags by value, as reported (``'solved'``, ``'iteration limit'``, ...).
DAQP_EXITFLAGS = {int(e): e.text for e in DaqpExit}
#: DAQP's infinity (bounds beyond it are treated as absent).
DAQP_INF = 1e30
BACKENDS = ('daqp', 'osqp')


class OSQPBackend:
    """OSQP on ``A = [I; Ht]`` (sparse), warm-started from the previous solution."""

    name = 'osqp'

    def __init__(self, P: np.ndarray, Ht, lb: np.ndarray, ub: np.ndarray, ht: np.ndarray,
                 settings, residual_tol: float):
        import osqp

        self._status = osqp.SolverStatus
        self._SOLVED = osqp.SolverStatus.OSQP_SOLVED
        self._INACCURATE = osqp.SolverStatus.OSQP_SOLVED_INACCURATE
        n = P.shape[0]
        self.nb = n
        Ht = sp.csc_matrix(Ht)
        A = sp.vstack([sp.eye(n), Ht]).tocsc()
        self._l = np.concatenate([lb, np.full(Ht.shape[0], -np.inf)])
        self._u = np.concatenate([ub, ht], dtype=float)   # float: ht is written into it
        self.residual_tol = residual_tol
        self._solver = osqp.OSQP()
        self._solver.setup(P=sp.csc_matrix(np.triu(P)), q=np.zeros(n), A=A, l=self._l,
                           u=self._u, **settings.osqp_kwargs())

    def solve(self, q: np.ndarray, ht: np.ndarray, residual) -> tuple[np.ndarray | None,
                                                                     str, int]:
        """``residual(x)``: the largest constraint violation of ``x``, used to accept an
        inaccurate answer."""
        self._u[self.nb:] = ht
        self._solver.update(q=q, u=self._u)
        res = self._solver.solve(raise_error=False)
        code = self._status(res.info.status_val)
        x = res.x
        finite = x is not None and bool(np.all(np.isfinite(x)))
        # an inaccurate answer counts only if it is feasible within the tolerance
        ok = finite and (code is self._SOLVED or (code is self._INACCURATE
                                                  and residual(x) <= self.residual_tol))
        return (x if ok else None), str(res.info.status), int(res.info.iter)


class DAQPBackend:
    """DAQP with the box as simple bounds and ``Ht`` dense; the workspace (the Cholesky
    factor of ``P`` and the transformed constraints) is built once, a sample updates ``q``
    and the upper bounds, and the solve starts from the previous active set."""

    name = 'daqp'

    def __init__(self, P: np.ndarray, Ht, lb: np.ndarray, ub: np.ndarray, ht: np.ndarray,
                 settings, residual_tol: float):
        import daqp

        n = P.shape[0]
        self.nb = n
        Ht = Ht.toarray() if sp.issparse(Ht) else np.asarray(Ht, dtype=float)
        self._bu = np.ascontiguousarray(np.concatenate([ub, ht]), dtype=float)
        bl = np.concatenate([lb, np.full(Ht.shape[0], -DAQP_INF)])
        self._model = daqp.Model()
        flag, _ = self._model.setup(np.ascontiguousarray(P, dtype=float), np.zeros(n),
                                    np.ascontiguousarray(Ht, dtype=float), self._bu,
                                    np.ascontiguousarray(bl, dtype=float))
        if flag < 0:
            raise SolverError(f'DAQP setup failed: exit flag {flag} (the Hessian must be '
                              'positive definite)')
        self._model.settings = settings.daqp_settings()

    def solve(self, q: np.ndarray, ht: np.ndarray, residual=None
              ) -> tuple[np.ndarray | None, str, int]:
        self._bu[self.nb:] = ht
        flag = self._model.update(f=q, bupper=self._bu)
        if flag < 0:
            return None, f'daqp update failed (exit flag {flag})', 0
        x, _, flag, info = self._model.solve()
        solved = flag == DaqpExit.SOLVED
        ok = solved and bool(np.all(np.isfinite(x)))
        status = DAQP_EXITFLAGS.get(flag, f'daqp exit flag {flag}')
        if solved and not ok:
            status = 'daqp: non-finite solution'
        return (np.array(x) if ok else None), status, int(info['iterations'])


def make_backend(P: np.ndarray, Ht, lb: np.ndarray, ub: np.ndarray, ht: np.ndarray,
                 settings, residual_tol: float):
    """The backend ``settings.qp_backend`` for ``min 0.5 x'Px + q'x``, ``lb <= x <= ub``,
    ``Ht x <= ht`` (``ht`` here only the initial value). SolverError if the setup fails."""
    cls = {'daqp': DAQPBackend, 'osqp': OSQPBackend}.get(settings.qp_backend)
    if cls is None:
        raise ValueError(f'qp_backend must be one of {BACKENDS}, got {settings.qp_backend!r}')
    try:
        return cls(P, Ht, lb, ub, ht, settings, residual_tol)
    except SolverError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise SolverError(f'{cls.name} setup failed: {exc}') from exc
