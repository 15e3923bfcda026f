"""Terminal sets: the maximal positively invariant polytope of ``xbar_j+ = Abar_Kj xbar_j``
under ``K_j xbar_j in U_j`` (Gilbert and Tan 1991), and invariance checks of given sets.

The paper (Section 6.1) names the Euclidean unit ball as the terminal set of its academic
example; :func:`check_ball_invariance` tests that claim instead of assuming it, and the
computed polytopes are used instead wherever it fails.

A polytope's LP proof (:func:`check_polytope_invariance`, one LP per facet and input) can be
kept as the LPs' dual multipliers (:class:`PolytopeCertificate`, :func:`polytope_certificate`)
and checked again without an LP, in numpy (:func:`check_polytope_certificate`): how a stored
design's sets are re-proven in a fraction of the time.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog, nnls

from dnc_mpc_ros.errors import DesignError, ModelError
from dnc_mpc_ros.core.model import as_matrix, as_vector, check_vector
from dnc_mpc_ros.arrays import frozen_array

#: An inequality ``a'x <= h`` counts as redundant when its LP maximum over the others is at
#: most ``h + REDUNDANCY_TOL |h|`` (relative: the same decision in any units).
REDUNDANCY_TOL = 1e-9
#: A set is accepted as invariant (admissible) when every relative margin is at most this.
CHECK_TOL = 1e-7


@dataclass(frozen=True)
class Polytope:
    """``{x : H x <= h}``; ``kind`` says how it was made (``'maximal'``: the maximal
    positively invariant set; ``'maximal-in-box'``: the same within a state box, see
    :func:`terminal_polytope`)."""

    H: np.ndarray
    h: np.ndarray
    kind: str = 'maximal'

    @property
    def dim(self) -> int:
        return self.H.shape[1]

    @property
    def n_facets(self) -> int:
        return self.H.shape[0]

    def contains(self, x: np.ndarray, tol: float = 1e-9) -> bool:
        return bool(np.all(self.H @ check_vector(x, 'x', self.dim) <= self.h + tol))

    def to_dict(self) -> dict:
        return {'H': self.H.tolist(), 'h': self.h.tolist(), 'kind': self.kind}


#: ``scipy.optimize.linprog``'s ``status`` codes (scipy has no enum for them).
LP_OPTIMAL, LP_ITERATION_LIMIT, LP_INFEASIBLE, LP_UNBOUNDED, LP_NUMERICAL = 0, 1, 2, 3, 4


def _lp_max_dual(c: np.ndarray, H: np.ndarray, h: np.ndarray
                 ) -> tuple[float, np.ndarray | None]:
    """:func:`_lp_max` with the LP's multipliers ``y >= 0`` (``H' y = c`` and ``y'h`` the
    maximum, up to the solver's tolerances) when it is optimal, else None. linprog minimizes
    ``-c'x``: HiGHS's ``ineqlin.marginals`` are ``d(-max)/dh <= 0``, so ``y = -marginals``
    (clipped at 0: a multiplier within round-off of 0 on the wrong side)."""
    res = linprog(-c, A_ub=H, b_ub=h, bounds=(None, None), method='highs')
    if res.status == LP_OPTIMAL:
        ineq = getattr(res, 'ineqlin', None)
        marg = None if ineq is None else getattr(ineq, 'marginals', None)
        y = None if marg is None else np.maximum(-np.asarray(marg, dtype=float), 0.0)
        return float(-res.fun), y
    if res.status == LP_UNBOUNDED:
        return np.inf, None
    if res.status in (LP_INFEASIBLE, LP_NUMERICAL):
        feas = linprog(np.zeros_like(c), A_ub=H, b_ub=h, bounds=(None, None), method='highs')
        if feas.status == LP_OPTIMAL:
            return np.inf, None
        raise DesignError(f'invariant-set LP: the polytope is empty ({feas.message})')
    raise DesignError(f'invariant-set LP failed: {res.message}')


def _lp_max(c: np.ndarray, H: np.ndarray, h: np.ndarray) -> float:
    """``max c'x s.t. H x <= h`` over all of ``R^n`` (no artificial bounds); ``+inf`` when
    unbounded, decided by the LP's own status (scipy ``linprog``: 3 = unbounded; HiGHS may
    answer 2 or 4, "infeasible or unbounded", for an unbounded LP: then a feasibility LP
    decides). Raises DesignError when ``{H x <= h}`` is empty or the LP fails.
    """
    return _lp_max_dual(c, H, h)[0]


def _exceeds(value: float, bound: float, tol: float) -> bool:
    """``value > bound`` beyond the relative tolerance ``tol * |bound|`` (scale-free)."""
    return value > bound + tol * abs(bound)


def _column_scale(G: np.ndarray, g: np.ndarray) -> np.ndarray:
    """A diagonal change of coordinates ``x = diag(d) z`` that puts ``G x <= g`` in units of
    its bounds: ``d_i = 1 / max_r |G_ri| / |g_r|`` (rows with ``g_r != 0``). Only the LPs run
    in ``z``: it changes no set and no decision, only the conditioning of the LPs. A column
    that no row sees keeps ``d_i = 1``.
    """
    rows = np.abs(g) > 0
    if not rows.any():
        return np.ones(G.shape[1])
    big = (np.abs(G[rows]) / np.abs(g[rows])[:, None]).max(axis=0)
    return np.where(big > 0, 1.0 / np.where(big > 0, big, 1.0), 1.0)


class _ScaledLP:
    """``max c'x s.t. H x <= h`` solved in the coordinates ``x = diag(d) z`` with every row
    scaled to unit infinity norm; the values are those of the original LP."""

    def __init__(self, d: np.ndarray):
        self.d = d

    def rows(self, H: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The LP's rows ``G z <= g``: ``G = H diag(d)`` row-scaled to unit infinity norm
        (zero rows dropped; DesignError when one of them reads ``0 <= h < 0``)."""
        Hz = H * self.d
        rn = np.abs(Hz).max(axis=1)
        keep = rn > 0
        if np.any(h[~keep] < 0):
            raise DesignError('invariant-set LP: the polytope is empty (a row 0 <= h < 0)')
        return Hz[keep] / rn[keep, None], h[keep] / rn[keep]

    def max(self, c: np.ndarray, H: np.ndarray, h: np.ndarray) -> float:
        return _lp_max(c * self.d, *self.rows(H, h))


def _normalize(H: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norms = np.linalg.norm(H, axis=1)
    keep = norms > 0
    return H[keep] / norms[keep, None], h[keep] / norms[keep]


def remove_redundant(H: np.ndarray, h: np.ndarray, scale: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Drop every inequality implied by the others (one unbounded LP per row): row ``r`` goes
    when ``max H_r x`` over the other rows is at most ``h_r (1 + REDUNDANCY_TOL)``. Keeping a
    redundant row is always safe, so the tolerance only decides borderline duplicates.
    ``scale``: the LPs' column scaling (default :func:`_column_scale` of ``H x <= h``).
    """
    H = np.asarray(H, float)
    h = np.asarray(h, float)
    lp = _ScaledLP(_column_scale(H, h) if scale is None else scale)
    H, h = _normalize(H, h)
    keep = np.ones(H.shape[0], dtype=bool)
    for r in range(H.shape[0]):
        keep[r] = False
        if not keep.any():
            keep[r] = True
            continue
        if _exceeds(lp.max(H[r], H[keep], h[keep]), h[r], REDUNDANCY_TOL):
            keep[r] = True
    return H[keep], h[keep]


def _admissible_rows(K: np.ndarray, u_lower: np.ndarray, u_upper: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``G x <= g`` for ``u_lower <= K x <= u_upper``."""
    return np.vstack([K, -K]), np.concatenate([u_upper, -u_lower])


def _check_gain_and_bounds(func: str, A_K, K, u_lower, u_upper):
    """Validate the arguments shared by the functions of this module (ModelError naming the
    argument): ``A_K`` square and finite, ``K`` ``m x n`` and finite, finite bounds with
    ``u_lower < 0 < u_upper``."""
    A_K = as_matrix(A_K, f'{func}: A_K')
    if A_K.shape[0] != A_K.shape[1]:
        raise ModelError(f'{func}: A_K', f'must be square, got {A_K.shape}')
    n = A_K.shape[0]
    try:
        K = np.atleast_2d(np.asarray(K, dtype=float))
    except (TypeError, ValueError) as exc:
        raise ModelError(f'{func}: K', f'not a numeric matrix ({exc})') from exc
    K = as_matrix(K, f'{func}: K')
    if K.shape[1] != n:
        raise ModelError(f'{func}: K', f'expected {n} columns (the size of A_K), got '
                                        f'shape {K.shape}')
    m = K.shape[0]
    lo = as_vector(u_lower, f'{func}: u_lower', m)
    hi = as_vector(u_upper, f'{func}: u_upper', m)
    for name, v in (('u_lower', lo), ('u_upper', hi)):
        if not np.all(np.isfinite(v)):
            raise ModelError(f'{func}: {name}', f'bounds must be finite, got {v}')
    if np.any(lo >= 0) or np.any(hi <= 0):
        raise ModelError(f'{func}: u_lower', f'need u_lower < 0 < u_upper (the origin inside '
                                             f'the input set), got {lo} and {hi}')
    return A_K, K, lo, hi


def maximal_invariant_set(A_K: np.ndarray, K: np.ndarray, u_lower: np.ndarray,
                          u_upper: np.ndarray, max_steps: int = 500,
                          box: np.ndarray | None = None) -> Polytope:
    """The maximal positively invariant set of ``x+ = A_K x`` with ``u_lower <= K x <= u_upper``
    (and ``|x_i| <= box_i`` when ``box`` is given: then the set is bounded whatever the
    observability of ``(A_K, K)``).

    Gilbert-Tan: ``O_k = {x : G A_K^t x <= g, t = 0..k}``; stop at the first ``k`` where every
    row of ``G A_K^(k+1)`` is redundant for ``O_k`` (an LP per row), then remove redundant
    rows. Every LP runs over all of ``R^n``, without artificial bounds, so an unbounded
    ``O_k`` is seen as such (the LP's own status) and never taken for finitely determined;
    the LPs run in coordinates scaled by the bounds (:func:`_column_scale`), and redundancy
    is decided with a tolerance relative to the bound, so the result does not depend on the
    units. Requires ``A_K`` Schur; raises DesignError if not finitely determined in
    ``max_steps``, ModelError (naming the argument) on bad input.
    """
    A_K, K, lo, hi = _check_gain_and_bounds('maximal_invariant_set', A_K, K, u_lower, u_upper)
    if not isinstance(max_steps, (int, np.integer)) or isinstance(max_steps, bool) \
            or max_steps < 1:
        raise ModelError('maximal_invariant_set: max_steps',
                         f'must be a positive integer, got {max_steps!r}')
    if A_K.size and np.abs(np.linalg.eigvals(A_K)).max() >= 1.0:
        raise DesignError('maximal_invariant_set: A_K is not Schur stable')
    G, g = _admissible_rows(K, lo, hi)
    n = A_K.shape[0]
    kind = 'maximal'
    if box is not None:
        box = as_vector(box, 'maximal_invariant_set: box', n)
        if not np.all(np.isfinite(box) & (box > 0)):
            raise ModelError('maximal_invariant_set: box', f'must be positive and finite, '
                                                           f'got {box}')
        G = np.vstack([G, np.eye(n), -np.eye(n)])
        g = np.concatenate([g, box, box])
        kind = 'maximal-in-box'
    obs, Ak = [], np.eye(n)
    for _ in range(max(n, 1)):
        obs.append(G @ Ak)
        Ak = Ak @ A_K
    lp = _ScaledLP(_column_scale(np.vstack(obs), np.tile(g, len(obs))))
    H, h = G.copy(), g.copy()
    Ak = np.eye(n)
    for _ in range(max_steps):
        Ak = Ak @ A_K
        new_H = G @ Ak
        redundant = True
        for r in range(new_H.shape[0]):
            if _exceeds(lp.max(new_H[r], H, h), g[r], REDUNDANCY_TOL):
                redundant = False
                break
        if redundant:
            Hr, hr = remove_redundant(H, h, scale=lp.d)
            return Polytope(H=frozen_array(Hr), h=frozen_array(hr), kind=kind)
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
    A_K, K, u_lower, u_upper = _check_gain_and_bounds('check_ellipsoid_invariance', A_K, K,
                                                      u_lower, u_upper)
    W = as_matrix(W, 'check_ellipsoid_invariance: W', A_K.shape)
    if not (np.isfinite(level) and level > 0):
        raise ModelError('check_ellipsoid_invariance: level', f'must be positive, got {level}')
    try:
        L = np.linalg.cholesky(W)              # W = L L'
    except np.linalg.LinAlgError as exc:
        raise ModelError('check_ellipsoid_invariance: W', 'must be positive definite') from exc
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
    if not (np.isfinite(radius) and radius > 0):
        raise ModelError('check_ball_invariance: radius', f'must be positive, got {radius}')
    n = as_matrix(A_K, 'check_ball_invariance: A_K').shape[0]
    return check_ellipsoid_invariance(np.eye(n), A_K, K, u_lower, u_upper, radius ** 2,
                                      kind=f'ball(r={radius})')


@dataclass(frozen=True)
class _PolytopeSystem:
    """A polytope check in the coordinates of its LPs (see :func:`check_polytope_invariance`):
    ``P = {z : G z <= g}`` with ``x = diag(d) z``, the objective rows (``z`` coordinates) of
    the invariance rows ``H_r A_K`` and the admissibility rows ``+-K_r``, and what their
    maxima are compared with."""

    h: np.ndarray             # the normalized right-hand sides (x coordinates)
    G: np.ndarray             # the LP rows (z coordinates, unit infinity norm)
    g: np.ndarray
    C_inv: np.ndarray         # H_r A_K diag(d), one row per facet
    C_adm: np.ndarray         # K_0 d, -K_0 d, K_1 d, -K_1 d, ...
    adm_bound: np.ndarray     # u_upper_0, -u_lower_0, u_upper_1, ...
    inv_scale: np.ndarray     # h_r when h_r > 0, else max |h|
    complete: bool            # no row of H vanished in z (underflow): G has a row per facet

    @property
    def n_rows(self) -> int:
        return self.G.shape[0]

    @property
    def dim(self) -> int:
        return self.G.shape[1]

    def report(self, inv_max: np.ndarray, adm_max: np.ndarray) -> InvarianceReport:
        """The verdict from (bounds of) the rows' maxima: relative margins against
        CHECK_TOL."""
        inv = (np.asarray(inv_max, float) - self.h) / self.inv_scale
        adm = np.asarray(adm_max, float) / self.adm_bound - 1.0
        inv_margin = float(np.max(inv)) if inv.size else 0.0
        adm_margin = float(np.max(adm))
        return InvarianceReport(set_kind='polytope', invariant=bool(inv_margin <= CHECK_TOL),
                                admissible=bool(adm_margin <= CHECK_TOL),
                                invariance_margin=inv_margin,
                                admissibility_margin=adm_margin)


def _polytope_system(func: str, poly: Polytope, A_K, K, u_lower, u_upper) -> _PolytopeSystem:
    """Validate the arguments of a polytope check (ModelError naming the argument) and put
    them in the coordinates of its LPs."""
    A_K, K, lo, hi = _check_gain_and_bounds(func, A_K, K, u_lower, u_upper)
    Hp = as_matrix(getattr(poly, 'H', None), f'{func}: poly.H')
    hp = as_vector(getattr(poly, 'h', None), f'{func}: poly.h', Hp.shape[0])
    if Hp.shape[1] != A_K.shape[0]:
        raise ModelError(f'{func}: poly.H', f'expected {A_K.shape[0]} columns (the size of '
                                            f'A_K), got shape {Hp.shape}')
    if not np.all(np.isfinite(hp)):
        raise ModelError(f'{func}: poly.h', 'contains non-finite entries')
    H, h = _normalize(Hp, hp)
    # scale by how far the dynamics must carry a state before a row sees it (H A_K^t, t <= n)
    n = A_K.shape[0]
    seen, Ak = [], np.eye(n)
    for _ in range(n + 1):
        seen.append(H @ Ak)
        Ak = Ak @ A_K
    lp = _ScaledLP(_column_scale(np.vstack(seen), np.tile(h, n + 1)))
    G, g = lp.rows(H, h)
    set_scale = float(np.max(np.abs(h))) if h.size and np.max(np.abs(h)) > 0 else 1.0
    C_adm = np.empty((2 * K.shape[0], n))
    C_adm[0::2], C_adm[1::2] = K, -K
    adm_bound = np.empty(2 * K.shape[0])
    adm_bound[0::2], adm_bound[1::2] = hi, -lo
    return _PolytopeSystem(h=h, G=G, g=g, C_inv=(H @ A_K) * lp.d, C_adm=C_adm * lp.d,
                           adm_bound=adm_bound, inv_scale=np.where(h > 0, h, set_scale),
                           complete=G.shape[0] == H.shape[0])


def check_polytope_invariance(poly: Polytope, A_K: np.ndarray, K: np.ndarray,
                              u_lower: np.ndarray, u_upper: np.ndarray) -> InvarianceReport:
    """LP proof of ``{H x <= h}``: ``max H_r A_K x <= h_r`` and ``max +-K x <= bounds``.

    Every LP runs over all of ``R^n`` (no artificial bounds): an unbounded set with a
    growing direction gives an infinite margin, never a finite one. Margins are relative,
    ``sup H_r A_K x / h_r - 1`` (rows normalized; ``h_r <= 0`` rows use ``max |h|``) and
    ``sup K_r x / bound - 1``, so the verdict (margin ``<= CHECK_TOL``) does not depend on
    the units. ModelError (naming the argument) on bad input.

    The LPs run in scaled coordinates ``x = diag(d) z``, ``d`` from the rows ``H A_K^t``
    (``t <= n``, :func:`_column_scale`), each row scaled to unit infinity norm; their duals
    give the multipliers of :func:`polytope_certificate`.
    """
    s = _polytope_system('check_polytope_invariance', poly, A_K, K, u_lower, u_upper)
    return s.report([_lp_max(c, s.G, s.g) for c in s.C_inv],
                    [_lp_max(c, s.G, s.g) for c in s.C_adm])


#: How much of a polytope's rows and objectives a :class:`PolytopeCertificate` may leave
#: outside the span of its basis (a cylinder's axis: the unobservable directions of
#: ``(A_K, K)``, along which a maximal invariant set is unbounded), in the coordinates of
#: the LPs of :func:`check_polytope_invariance`: the largest entry of the part left out,
#: absolute for the rows (unit infinity norm), relative to its largest entry for an
#: objective. 100 times below HiGHS's feasibility tolerance (1e-7) in the same coordinates.
LINEALITY_TOL = 1e-9


@dataclass(frozen=True)
class PolytopeCertificate:
    """LP-duality multipliers that prove a polytope positively invariant and admissible
    without an LP (:func:`check_polytope_certificate`; made by :func:`polytope_certificate`).

    Everything is in the coordinates of the LPs of :func:`check_polytope_invariance`
    (``P = {z : G z <= g}``, its rows normalized, ``x = diag(d) z``, every row scaled to
    unit infinity norm); every multiplier row is a ``y >= 0`` on the ``R`` rows of ``G``
    (the non-zero rows of ``poly.H``, in order), for an objective restricted to ``w = W'z``.

    Attributes:
        basis: ``W``, ``(n, k)``: the directions the proof sees (the identity for a bounded
            set; for a cylinder a basis of its rows' span, ``k < n``).
        invariance: ``(R, R)``, row ``r`` for the objective ``H_r A_K``.
        admissibility: ``(2m, R)``, the objectives ``K_0, -K_0, K_1, -K_1, ...``.
        box: ``(2k, R)``, the objectives ``e_0, .., e_{k-1}, -e_0, .., -e_{k-1}`` in ``w``
            (they bound ``||w||_inf`` over the set).
    """

    basis: np.ndarray
    invariance: np.ndarray
    admissibility: np.ndarray
    box: np.ndarray

    FIELDS = ('basis', 'invariance', 'admissibility', 'box')

    def __post_init__(self):
        for name in self.FIELDS:
            try:
                arr = frozen_array(getattr(self, name))
            except (TypeError, ValueError) as exc:
                raise ModelError(f'certificate.{name}', f'not a numeric array ({exc})') from exc
            object.__setattr__(self, name, arr)

    def to_dict(self) -> dict:
        """JSON-able and sparse (a basic LP dual has at most ``k`` non-zero entries a row):
        per field ``{'shape': [rows, columns], 'index': [flat indices], 'value': [entries]}``
        (floats printed exactly: ``json`` writes their ``repr``)."""
        out = {}
        for name in self.FIELDS:
            arr = getattr(self, name)
            flat = arr.reshape(-1)
            idx = np.flatnonzero(flat)
            out[name] = {'shape': list(arr.shape), 'index': idx.tolist(),
                         'value': flat[idx].tolist()}
        return out

    @classmethod
    def from_dict(cls, data) -> 'PolytopeCertificate':
        """The inverse of :meth:`to_dict`; ModelError naming the field when malformed (what
        the entries prove is :func:`check_polytope_certificate`'s business)."""
        if not isinstance(data, dict):
            raise ModelError('certificate', f'expected a mapping, got {type(data).__name__}')
        arrays = {}
        for name in cls.FIELDS:
            field = f'certificate.{name}'
            entry = data.get(name)
            if not isinstance(entry, dict):
                raise ModelError(field, 'missing or not a mapping')
            try:
                shape = tuple(int(v) for v in entry['shape'])
                idx = np.asarray(entry['index'], dtype=np.int64).reshape(-1)
                val = np.asarray(entry['value'], dtype=float).reshape(-1)
            except (KeyError, TypeError, ValueError, OverflowError) as exc:
                raise ModelError(field, f'needs shape, index and value ({exc})') from exc
            if len(shape) != 2 or min(shape) < 0 or shape[0] * shape[1] > 10 ** 8:
                raise ModelError(field, f'shape must be two (modest) sizes, got {shape}')
            size = shape[0] * shape[1]
            if idx.size != val.size or np.any(idx < 0) or np.any(idx >= size) \
                    or np.unique(idx).size != idx.size:
                raise ModelError(field, f'index must hold {val.size} distinct entries in '
                                        f'[0, {size})')
            arr = np.zeros(size)
            arr[idx] = val
            arrays[name] = arr.reshape(shape)
        return cls(**arrays)


def _basis_defect(s: _PolytopeSystem, W: np.ndarray) -> float:
    """The largest entry of ``X - (X W) W'`` over the rows ``X`` of ``G`` (absolute) and of
    the objectives (relative to each one's largest entry): how much of them the basis ``W``
    leaves out (``inf`` or NaN for an overflowing ``W``)."""
    with np.errstate(over='ignore', invalid='ignore'):
        worst = float(np.abs(s.G - (s.G @ W) @ W.T).max()) if s.G.size else 0.0
        for C in (s.C_inv, s.C_adm):
            if C.size:
                scale = np.abs(C).max(axis=1)
                scale = np.where(scale > 0, scale, 1.0)
                worst = max(worst, float((np.abs(C - (C @ W) @ W.T).max(axis=1) / scale).max()))
    return worst


def polytope_certificate(poly: Polytope, A_K: np.ndarray, K: np.ndarray,
                         u_lower: np.ndarray, u_upper: np.ndarray
                         ) -> PolytopeCertificate | None:
    """The multipliers of a :class:`PolytopeCertificate`, from LP duals.

    The basis ``W``: the identity, or the first ``k < n`` right singular vectors of ``G``
    for the smallest ``k`` that leaves out at most LINEALITY_TOL of the rows and objectives
    (a cylinder: the maximal invariant set of an ``(A_K, K)`` with unobservable directions).
    Then, over ``{w : G W w <= g}``, the LPs of :func:`check_polytope_invariance` (one per
    facet, two per input; objectives ``c W``) and ``2k`` LPs ``max +-w_i`` (its extent); the
    multipliers are their duals (HiGHS: ``y = -ineqlin.marginals``, linprog minimizing
    ``-c``), each polished on its support (:func:`polish_multipliers`). None when one of
    these LPs has no optimal dual (an unbounded set, a failed LP) or a row vanished in the
    LPs' coordinates. What the LPs found is not yet a proof:
    :func:`check_polytope_certificate` decides. ModelError (naming the argument) on bad
    input, DesignError when the polytope is empty.
    """
    s = _polytope_system('polytope_certificate', poly, A_K, K, u_lower, u_upper)
    if not s.complete or s.n_rows == 0:
        return None
    n = s.dim
    W = np.eye(n)
    _, _, Vt = np.linalg.svd(s.G, full_matrices=False)
    for k in range(1, min(Vt.shape[0] + 1, n)):
        if _basis_defect(s, Vt[:k].T) <= LINEALITY_TOL:
            W = Vt[:k].T.copy()
            break
    k = W.shape[1]
    Gw = s.G @ W
    rows = {'invariance': s.C_inv @ W, 'admissibility': s.C_adm @ W,
            'box': np.vstack([np.eye(k), -np.eye(k)])}
    found = {'basis': W}
    for name, C in rows.items():
        Y = np.zeros((C.shape[0], s.n_rows))
        for i, c in enumerate(C):
            _, y = _lp_max_dual(c, Gw, s.g)
            if y is None or y.shape != (s.n_rows,) or not np.all(np.isfinite(y)):
                return None
            Y[i] = polish_multipliers(Gw, c, y)
        found[name] = Y
    return PolytopeCertificate(**found)


def polish_multipliers(F: np.ndarray, c: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``y`` polished: the non-negative least-squares solution of ``F'v = c`` on the
    support of ``y`` (``scipy.optimize.nnls``, the other entries 0), when its residual
    ``||c - F'v||_1`` is smaller than that of ``y``; else ``y``.

    An LP dual from HiGHS satisfies ``F'y = c`` only to the solver's tolerance (about
    1e-9); :func:`check_polytope_certificate` charges that residual times the set's extent,
    which for an elongated set (extent 1e4 or more in the LPs' coordinates) exceeds
    CHECK_TOL. On the dual's own support (the active facets of the optimum) the equations
    are solved to round-off, which keeps ``y >= 0`` and the support, so ``v'g`` stays the
    LP's optimum up to the same tolerance. What the polished multipliers prove is still
    decided by :func:`check_polytope_certificate`."""
    support = np.flatnonzero(y > 0)
    if support.size == 0:
        return y
    v_s, _ = nnls(F[support].T, c)
    v = np.zeros_like(y)
    v[support] = v_s
    if np.all(np.isfinite(v)) and np.abs(c - v @ F).sum() < np.abs(c - y @ F).sum():
        return v
    return y


def _certificate_arrays(func: str, certificate, s: _PolytopeSystem) -> list[np.ndarray]:
    """``[W, Y_inv, Y_adm, Y_box]`` of ``certificate`` for the system ``s``: the right
    shapes, finite, the multipliers non-negative; else ModelError naming the field."""
    if not isinstance(certificate, PolytopeCertificate):
        raise ModelError(f'{func}: certificate', f'expected a PolytopeCertificate, got '
                                                 f'{type(certificate).__name__}')
    R, n = s.n_rows, s.dim
    out = []
    for name in PolytopeCertificate.FIELDS:
        field = f'{func}: certificate.{name}'
        try:
            Y = np.asarray(getattr(certificate, name), dtype=float)
        except (TypeError, ValueError) as exc:
            raise ModelError(field, f'not a numeric array ({exc})') from exc
        if name == 'basis':
            if Y.ndim != 2 or Y.shape[0] != n or not 1 <= Y.shape[1] <= n:
                raise ModelError(field, f'expected shape ({n}, k) with 1 <= k <= {n}, got '
                                        f'{Y.shape}')
            shape = Y.shape
        else:
            rows = {'invariance': R, 'admissibility': s.C_adm.shape[0],
                    'box': 2 * out[0].shape[1]}[name]
            shape = (rows, R)
        if Y.shape != shape:
            raise ModelError(field, f'expected shape {shape} (multipliers on the {R} rows of '
                                    f'the polytope), got {Y.shape}')
        if not np.all(np.isfinite(Y)):
            raise ModelError(field, 'contains non-finite entries')
        if name != 'basis' and np.any(Y < 0):
            raise ModelError(field, 'contains negative multipliers (weak duality needs '
                                    'y >= 0)')
        out.append(Y)
    return out


def check_polytope_certificate(poly: Polytope, A_K: np.ndarray, K: np.ndarray,
                               u_lower: np.ndarray, u_upper: np.ndarray,
                               certificate: PolytopeCertificate) -> InvarianceReport:
    """Numpy proof (no LP) of what :func:`check_polytope_invariance` decides, from the
    multipliers of ``certificate``: the same decision, never a wrong acceptance.

    In the coordinates of that check's LPs (rows normalized, ``x = diag(d) z``, every row
    scaled to unit infinity norm: ``P = {z : G z <= g}``) and on ``w = W'z`` (``W`` the
    certificate's basis), let ``F = G W`` and, for an objective row ``c``, ``c_w = W'c``.
    Every ``y >= 0`` gives, for every ``w`` with ``F w <= g`` (weak duality),

        ``c_w'w = y'F w + (c_w - F'y)'w <= y'g + ||c_w - F'y||_1 ||w||_inf``.

    The ``2k`` box rows ``+-e_i`` bound the extent: with ``beta = max y'g`` and
    ``rho = max ||+-e_i - F'y||_1`` over them, ``|w_i| <= beta + rho ||w||_inf`` for every
    ``i``, so when ``rho < 1`` every such ``w`` has ``||w||_inf <= B = beta / (1 - rho)`` (the
    set is bounded in ``w``; for ``rho >= 1`` the certificate proves nothing). Each row of
    ``H A_K`` and of ``+-K`` then has ``U = y'g + ||c_w - F'y||_1 B >= max c_w'w``, and the
    margins are those of :func:`check_polytope_invariance` with ``U`` in place of the LP's
    maximum (relative, against the same CHECK_TOL): upper bounds of its margins.

    With ``W = I`` (a bounded set) that is a proof for ``P`` itself. With ``k < n`` (a
    cylinder along the directions ``W`` leaves out, e.g. those ``(A_K, K)`` does not
    observe), it is a proof for the cylinder ``{z : F W'z <= g}`` and the objectives
    ``c_w W'``, after checking that these differ from ``G`` and ``c`` by at most
    LINEALITY_TOL (largest entry; relative for ``c``) -- the level at which the LP check,
    whose solver decides feasibility to 1e-7 in the same coordinates, cannot tell them
    apart either; the set is then invariant and admissible up to that perturbation of its
    rows. An accepted certificate proves what the LP check accepts; it may refuse what the
    LP check accepts (a loose or wrong certificate, an unbounded set), never the converse.

    The rounding of the sums above is bounded (``gamma_k`` times the sums of magnitudes) and
    added to ``U`` and ``B``; like the LP check, it takes the computed data ``F, g, c_w`` as
    exact. The set must hold the origin (``g >= 0``), the witness that it is not empty (the
    LP check refuses an empty set; an empty set would pass every bound); every closed
    invariant set of a Schur ``A_K`` holds it.

    Not proven (both margins ``inf``): ``rho >= 1``, a basis leaving out more than
    LINEALITY_TOL, a row ``g_r < 0``, a non-finite bound. ModelError naming the argument on
    bad input, ``certificate.<field>`` included: wrong shapes, non-finite entries, negative
    multipliers.
    """
    func = 'check_polytope_certificate'
    s = _polytope_system(func, poly, A_K, K, u_lower, u_upper)
    W, Y_inv, Y_adm, Y_box = _certificate_arrays(func, certificate, s)
    unproven = InvarianceReport(set_kind='polytope', invariant=False, admissible=False,
                                invariance_margin=np.inf, admissibility_margin=np.inf)
    if not s.complete or np.any(s.g < 0) or not _basis_defect(s, W) <= LINEALITY_TOL:
        return unproven
    k = W.shape[1]
    F = s.G @ W
    longest = s.n_rows + k + 8          # the longest sum, with room for the final operations
    u = np.finfo(float).eps / 2
    gamma = longest * u / (1 - longest * u)
    F_abs = np.abs(F)

    def bounds(C: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Upper bounds of ``y'g`` and ``||c_w - F'y||_1`` per row, rounding included."""
        lin = Y @ s.g
        lin = lin + gamma * lin                                  # g >= 0, y >= 0
        res = np.abs(C - Y @ F).sum(axis=1)
        res = res + gamma * (np.abs(C).sum(axis=1) + (Y @ F_abs).sum(axis=1) + res)
        return lin, res

    with np.errstate(over='ignore', invalid='ignore'):
        beta, rho = bounds(np.vstack([np.eye(k), -np.eye(k)]), Y_box)
        beta, rho = float(beta.max()) * (1 + gamma), float(rho.max()) * (1 + gamma)
        if not rho < 1.0:
            return unproven
        B = beta / (1.0 - rho) * (1 + gamma) ** 2
        if not np.isfinite(B):
            return unproven
        U = []
        for C, Y in ((s.C_inv @ W, Y_inv), (s.C_adm @ W, Y_adm)):
            lin, res = bounds(C, Y)
            U.append((lin + res * B) * (1 + gamma) ** 2)
    if not all(np.all(np.isfinite(v)) for v in U):
        return unproven
    return s.report(U[0], U[1])


def ellipsoid_box(A_K: np.ndarray, K: np.ndarray, u_lower: np.ndarray, u_upper: np.ndarray
                  ) -> np.ndarray:
    """The bounding box of an invariant, admissible ellipsoid ``{x' X x <= c}``: ``X`` solves
    ``A_K' X A_K - X = -I`` (so the ellipsoid is invariant), ``c`` is the largest level with
    ``|k_r x| <= min(u_upper_r, -u_lower_r)`` on it (``c = min_r b_r^2 / (k_r X^-1 k_r')``);
    ``box_i = sqrt(c (X^-1)_ii)``. The maximal invariant set within that box contains the
    ellipsoid, so it is never smaller than that level set."""
    from scipy.linalg import solve_discrete_lyapunov

    A_K, K, lo, hi = _check_gain_and_bounds('ellipsoid_box', A_K, K, u_lower, u_upper)
    X = solve_discrete_lyapunov(A_K.T, np.eye(A_K.shape[0]))
    Xinv = np.linalg.inv(0.5 * (X + X.T))
    b = np.minimum(hi, -lo)
    reach = np.einsum('ij,jk,ik->i', K, Xinv, K)
    binds = reach > 0                          # a zero row of K binds no level
    # K = 0: no input bound binds; the unit level
    c = float(np.min(b[binds] ** 2 / reach[binds])) if np.any(binds) else 1.0
    return np.sqrt(c * np.diag(Xinv))


def terminal_polytope(A_K: np.ndarray, K: np.ndarray, u_lower: np.ndarray,
                      u_upper: np.ndarray) -> tuple[Polytope, InvarianceReport]:
    """A terminal set with its LP proof (:func:`check_polytope_invariance`): the maximal
    positively invariant set when it is proven invariant and admissible; else (a nearly
    unobservable ``(A_K, K)``: the maximal set is nearly unbounded, its LPs unbounded in
    floating point) the maximal invariant set within the box of :func:`ellipsoid_box`
    (``kind='maximal-in-box'``). Raises DesignError when neither is proven."""
    reasons = []
    for box in (None, 'ellipsoid'):
        try:
            poly = maximal_invariant_set(
                A_K, K, u_lower, u_upper,
                box=None if box is None else ellipsoid_box(A_K, K, u_lower, u_upper))
        except DesignError as exc:
            reasons.append(f'{"box" if box else "maximal"}: {exc}')
            continue
        rep = check_polytope_invariance(poly, A_K, K, u_lower, u_upper)
        if rep.ok:
            return poly, rep
        reasons.append(f'{poly.kind}: not proven invariant and admissible: {rep.to_dict()}')
    raise DesignError('no terminal set proven invariant and admissible: ' + '; '.join(reasons))
