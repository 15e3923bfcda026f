"""Terminal sets: the maximal positively invariant polytope of ``xbar_j+ = Abar_Kj xbar_j``
under ``K_j xbar_j in U_j`` (Gilbert and Tan 1991), and invariance checks of given sets.

The paper (Section 6.1) names the Euclidean unit ball as the terminal set of its academic
example; :func:`check_ball_invariance` tests that claim instead of assuming it, and the
computed polytopes are used instead wherever it fails.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from .errors import DesignError
from .model import _frozen

#: An inequality counts as redundant when its LP maximum is at most ``h + REDUNDANCY_TOL``.
REDUNDANCY_TOL = 1e-9


@dataclass(frozen=True)
class Polytope:
    """``{x : H x <= h}``."""

    H: np.ndarray
    h: np.ndarray

    @property
    def dim(self) -> int:
        return self.H.shape[1]

    @property
    def n_facets(self) -> int:
        return self.H.shape[0]

    def contains(self, x: np.ndarray, tol: float = 1e-9) -> bool:
        return bool(np.all(self.H @ np.asarray(x) <= self.h + tol))

    def to_dict(self) -> dict:
        return {'H': self.H.tolist(), 'h': self.h.tolist()}


#: LPs run inside the box ``|x_i| <= LP_BOX`` so they are never unbounded (HiGHS can report
#: an unbounded LP as infeasible); a maximum of the order of the box means "unbounded".
LP_BOX = 1e7


def _lp_max(c: np.ndarray, H: np.ndarray, h: np.ndarray) -> float:
    """``max c'x s.t. H x <= h``; ``+inf`` when unbounded."""
    res = linprog(-c, A_ub=H, b_ub=h, bounds=[(-LP_BOX, LP_BOX)] * H.shape[1], method='highs')
    if res.status == 3:  # unbounded
        return np.inf
    if res.status == 0 and -res.fun > 1e-3 * LP_BOX * np.linalg.norm(c, 1):
        return np.inf
    if res.status != 0:
        raise DesignError(f'invariant-set LP failed: {res.message}')
    return float(-res.fun)


def _normalize(H: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norms = np.linalg.norm(H, axis=1)
    keep = norms > 1e-12
    return H[keep] / norms[keep, None], h[keep] / norms[keep]


def remove_redundant(H: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop every inequality implied by the others (one LP per row)."""
    H, h = _normalize(H, h)
    keep = np.ones(H.shape[0], dtype=bool)
    for r in range(H.shape[0]):
        keep[r] = False
        if not keep.any():
            keep[r] = True
            continue
        val = _lp_max(H[r], H[keep], h[keep])
        if val > h[r] + REDUNDANCY_TOL:
            keep[r] = True
    return H[keep], h[keep]


def maximal_invariant_set(A_K: np.ndarray, K: np.ndarray, u_lower: np.ndarray,
                          u_upper: np.ndarray, max_steps: int = 500) -> Polytope:
    """The maximal positively invariant set of ``x+ = A_K x`` with ``u_lower <= K x <= u_upper``.

    Gilbert-Tan: ``O_k = {x : G A_K^t x <= g, t = 0..k}``; stop at the first ``k`` where every
    row of ``G A_K^(k+1)`` is redundant for ``O_k`` (an LP per row), then remove redundant
    rows. Requires ``A_K`` Schur; raises DesignError if not finitely determined in
    ``max_steps``.
    """
    A_K = np.asarray(A_K, dtype=float)
    K = np.atleast_2d(np.asarray(K, dtype=float))
    if np.abs(np.linalg.eigvals(A_K)).max() >= 1.0:
        raise DesignError('maximal_invariant_set: A_K is not Schur stable')
    G = np.vstack([K, -K])
    g = np.concatenate([np.asarray(u_upper, float), -np.asarray(u_lower, float)])
    H, h = G.copy(), g.copy()
    Ak = np.eye(A_K.shape[0])
    for _ in range(max_steps):
        Ak = Ak @ A_K
        new_H = G @ Ak
        redundant = True
        for r in range(new_H.shape[0]):
            if _lp_max(new_H[r], H, h) > g[r] + REDUNDANCY_TOL:
                redundant = False
                break
        if redundant:
            Hr, hr = remove_redundant(H, h)
            return Polytope(H=_frozen(Hr), h=_frozen(hr))
        H = np.vstack([H, new_H])
        h = np.concatenate([h, g])
    raise DesignError(f'maximal_invariant_set: not finitely determined within {max_steps} steps')


@dataclass(frozen=True)
class InvarianceReport:
    """Whether a set is positively invariant for ``x+ = A_K x`` and admissible for ``K``.

    Attributes:
        invariant: ``A_K S subset S``.
        admissible: ``K x in U`` for every ``x in S``.
        invariance_margin: worst ``sup (growth) - 1``, e.g. ``||A_K||_2 - 1`` for a ball
            (``<= 0`` when invariant).
        admissibility_margin: worst ``sup K x / bound - 1`` (``<= 0`` when admissible).
    """

    set_kind: str
    invariant: bool
    admissible: bool
    invariance_margin: float
    admissibility_margin: float

    @property
    def ok(self) -> bool:
        return self.invariant and self.admissible

    def to_dict(self) -> dict:
        return {'set': self.set_kind, 'invariant': self.invariant, 'admissible': self.admissible,
                'invariance_margin': self.invariance_margin,
                'admissibility_margin': self.admissibility_margin, 'ok': self.ok}


def check_ellipsoid_invariance(W: np.ndarray, A_K: np.ndarray, K: np.ndarray,
                               u_lower: np.ndarray, u_upper: np.ndarray,
                               level: float = 1.0, kind: str = 'ellipsoid'
                               ) -> InvarianceReport:
    """Check ``E = {x : x' W x <= level}``: invariant iff ``A_K' W A_K <= W``; admissible iff
    ``sqrt(level * k' W^-1 k) <= bound`` for every row ``k`` of ``K``.
    """
    W = np.asarray(W, float)
    L = np.linalg.cholesky(W)                  # W = L L'
    Linv = np.linalg.inv(L)
    growth = np.linalg.norm(L.T @ A_K @ Linv.T, 2)   # sup_{x'Wx=1} sqrt((A x)' W (A x))
    Winv = np.linalg.inv(W)
    K = np.atleast_2d(K)
    reach = np.sqrt(level * np.einsum('ij,jk,ik->i', K, Winv, K))
    worst = max(float(np.max(reach / np.asarray(u_upper, float))),
                float(np.max(reach / -np.asarray(u_lower, float))))
    return InvarianceReport(set_kind=kind, invariant=bool(growth <= 1.0 + 1e-12),
                            admissible=bool(worst <= 1.0 + 1e-12),
                            invariance_margin=float(growth - 1.0),
                            admissibility_margin=float(worst - 1.0))


def check_ball_invariance(A_K: np.ndarray, K: np.ndarray, u_lower: np.ndarray,
                          u_upper: np.ndarray, radius: float = 1.0) -> InvarianceReport:
    """Check the Euclidean ball ``{||x||_2 <= radius}`` (invariant iff ``||A_K||_2 <= 1``)."""
    n = np.asarray(A_K).shape[0]
    return check_ellipsoid_invariance(np.eye(n), A_K, K, u_lower, u_upper, radius ** 2,
                                      kind=f'ball(r={radius})')


def check_polytope_invariance(poly: Polytope, A_K: np.ndarray, K: np.ndarray,
                              u_lower: np.ndarray, u_upper: np.ndarray) -> InvarianceReport:
    """LP check of ``{H x <= h}``: ``max H_r A_K x <= h_r`` and ``max +-K x <= bounds``."""
    HA = poly.H @ A_K
    inv_margin = max(_lp_max(HA[r], poly.H, poly.h) - poly.h[r] for r in range(HA.shape[0]))
    K = np.atleast_2d(K)
    adm = []
    for r in range(K.shape[0]):
        adm.append(_lp_max(K[r], poly.H, poly.h) / u_upper[r] - 1.0)
        adm.append(_lp_max(-K[r], poly.H, poly.h) / -u_lower[r] - 1.0)
    adm_margin = max(adm)
    return InvarianceReport(set_kind='polytope', invariant=bool(inv_margin <= 1e-7),
                            admissible=bool(adm_margin <= 1e-7),
                            invariance_margin=float(inv_margin),
                            admissibility_margin=float(adm_margin))
