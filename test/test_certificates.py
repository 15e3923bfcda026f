"""LP-duality certificates of terminal polytopes (core/invariant.py) and their use by the design
cache: a stored set is proven in numpy from its multipliers, the LPs only decide when they
are missing or prove nothing, and no certificate admits a set the LPs refuse."""
from __future__ import annotations

import json

import numpy as np
import pytest

import dnc_mpc_ros.core.invariant as invariant
from dnc_mpc_ros.core.design import DnCDesign
from dnc_mpc_ros.core.design_cache import build_cached, cache_path, design_key, load_stored
from dnc_mpc_ros.core.invariant import (Polytope, PolytopeCertificate,
                                        check_polytope_certificate, check_polytope_invariance,
                                        maximal_invariant_set, polytope_certificate)
from dnc_mpc_ros.core.transform import Reformulation
from dnc_mpc_ros.errors import ModelError
from dnc_mpc_ros.examples.academic import load_academic
from dnc_mpc_ros.examples.generated import random_problem

LO, HI = np.array([-1.0]), np.array([2.0])


def _cylinder_case():
    """Like the vehicle's terminal sets: ``(A_K, K)`` observes 2 of 6 states, so the maximal
    invariant set is a cylinder along the other 4 (unbounded, the rows of rank 2 up to
    round-off), in coordinates that mix them (and scale them over two decades)."""
    rng = np.random.default_rng(0)
    n = 6
    A0 = np.zeros((n, n))
    A0[:2, :2] = [[0.9, 0.3], [-0.2, 0.8]]
    A0[2:, 2:] = 0.5 * np.eye(n - 2) + 0.1 * np.triu(rng.standard_normal((n - 2, n - 2)), 1)
    A0[2:, :2] = 0.2 * rng.standard_normal((n - 2, 2))
    K0 = np.zeros((1, n))
    K0[0, :2] = [0.7, -0.4]
    T, _ = np.linalg.qr(rng.standard_normal((n, n)))
    T = T @ np.diag(np.logspace(0, 2, n))
    A, K = np.linalg.solve(T, A0 @ T), K0 @ T
    return maximal_invariant_set(A, K, LO, HI), A, K, LO, HI


@pytest.fixture(scope='module')
def academic_cases():
    ex = load_academic()
    d = ex.design()
    AK = d.terminal.closed_loop(d.reform)
    return [(poly, AK[j], d.terminal.K[j], ex.problem.u_lower[j], ex.problem.u_upper[j])
            for j, poly in enumerate(d.sets)]


@pytest.fixture(scope='module')
def cases(academic_cases):
    return [*academic_cases, _cylinder_case()]


def _round_trip(cert: PolytopeCertificate) -> PolytopeCertificate:
    return PolytopeCertificate.from_dict(json.loads(json.dumps(cert.to_dict())))


def _replace(cert: PolytopeCertificate, **fields) -> PolytopeCertificate:
    arrays = {name: np.array(getattr(cert, name)) for name in PolytopeCertificate.FIELDS}
    arrays.update(fields)
    return PolytopeCertificate(**arrays)


def _assert_agrees(args, cert):
    lp = check_polytope_invariance(*args)
    rep = check_polytope_certificate(*args, cert)
    assert lp.ok and rep.ok, (lp.to_dict(), rep.to_dict())
    # upper bounds of the LP's maxima: margins never below the LP's
    assert rep.invariance_margin >= lp.invariance_margin
    assert rep.admissibility_margin >= lp.admissibility_margin
    assert rep.invariance_margin <= 1e-9 and rep.admissibility_margin <= 1e-9


# ----------------------------------------------------------------------- the numpy check
def test_the_certificate_check_agrees_with_the_lp_check(cases):
    for args in cases:
        cert = _round_trip(polytope_certificate(*args))
        _assert_agrees(args, cert)
    # a bounded set is proven as it is (the identity basis); the cylinder on its 2 directions
    assert polytope_certificate(*cases[0]).basis.shape == (cases[0][0].dim,) * 2
    cyl = cases[-1]
    assert polytope_certificate(*cyl).basis.shape == (6, 2)
    assert not np.all(np.isfinite([_support(cyl[0], e) for e in np.eye(6)]))


def _support(poly, c):
    from scipy.optimize import linprog
    res = linprog(-c, A_ub=poly.H, b_ub=poly.h, bounds=(None, None), method='highs')
    return float(-res.fun) if res.status == 0 else np.inf


def test_a_set_made_non_invariant_is_refused_by_both_checks(cases):
    for args in cases:
        poly = args[0]
        cert = polytope_certificate(*args)
        refused = 0
        for r in range(poly.n_facets):
            h = np.array(poly.h)
            h[r] *= 0.5
            shrunk = Polytope(H=poly.H, h=h)
            if check_polytope_invariance(shrunk, *args[1:]).invariant:
                continue
            refused += 1
            assert not check_polytope_certificate(shrunk, *args[1:], cert).invariant
            # nor do the shrunk set's own LP duals prove it
            own = polytope_certificate(shrunk, *args[1:])
            assert own is None or not check_polytope_certificate(shrunk, *args[1:], own).ok
            if refused == 2:
                break
        assert refused > 0


def test_a_set_growing_beyond_its_input_bound_is_refused(cases):
    """Admissibility: the same set under a halved input bound."""
    for poly, A, K, lo, hi in cases:
        cert = polytope_certificate(poly, A, K, lo, hi)
        assert not check_polytope_invariance(poly, A, K, lo / 2, hi / 2).admissible
        assert not check_polytope_certificate(poly, A, K, lo / 2, hi / 2, cert).admissible


@pytest.mark.parametrize('field', ['invariance', 'admissibility', 'box'])
def test_a_negative_multiplier_is_refused_by_name(cases, field):
    args = cases[0]
    cert = polytope_certificate(*args)
    Y = np.array(getattr(cert, field))
    Y[0, -1] = -1e-12
    with pytest.raises(ModelError, match=f'certificate.{field}.*negative'):
        check_polytope_certificate(*args, _replace(cert, **{field: Y}))


@pytest.mark.parametrize('field', PolytopeCertificate.FIELDS)
@pytest.mark.parametrize('bad', [np.nan, np.inf])
def test_a_non_finite_entry_is_refused_by_name(cases, field, bad):
    args = cases[-1]
    cert = polytope_certificate(*args)
    Y = np.array(getattr(cert, field))
    Y[0, 0] = bad
    with pytest.raises(ModelError, match=f'certificate.{field}.*non-finite'):
        check_polytope_certificate(*args, _replace(cert, **{field: Y}))


def test_wrong_shapes_and_types_are_refused_by_name(cases):
    args = cases[0]
    cert = polytope_certificate(*args)
    for field in PolytopeCertificate.FIELDS:
        Y = np.array(getattr(cert, field))
        for wrong in (Y[:-1], Y[:, :-1], Y.reshape(-1), np.hstack([Y, np.zeros((len(Y), 1))])):
            # a basis of one column less is one (k = n - 1): then the box rows do not fit
            named = 'box' if field == 'basis' and wrong.shape == Y[:, :-1].shape else field
            with pytest.raises(ModelError, match=f'certificate.{named}'):
                check_polytope_certificate(*args, _replace(cert, **{field: wrong}))
    with pytest.raises(ModelError, match='certificate'):
        check_polytope_certificate(*args, cert.to_dict())
    with pytest.raises(ModelError, match='certificate.box'):
        PolytopeCertificate(basis=cert.basis, invariance=cert.invariance,
                            admissibility=cert.admissibility, box='not numbers')


def test_multipliers_of_another_set_prove_nothing(academic_cases):
    (p0, *rest0), (p1, *rest1) = academic_cases[0], academic_cases[1]
    c0, c1 = polytope_certificate(p0, *rest0), polytope_certificate(p1, *rest1)
    assert p0.n_facets != p1.n_facets
    with pytest.raises(ModelError, match='certificate'):
        check_polytope_certificate(p1, *rest1, c0)
    # the same set with its rows in another order: the multipliers no longer fit
    perm = np.random.default_rng(1).permutation(p0.n_facets)
    shuffled = Polytope(H=p0.H[perm], h=p0.h[perm])
    assert check_polytope_invariance(shuffled, *rest0).ok
    assert not check_polytope_certificate(shuffled, *rest0, c0).ok
    # another loop (that of set 1, same size) with set 0's multipliers
    assert not check_polytope_certificate(p0, *rest1, c0).ok
    assert check_polytope_certificate(p1, *rest1, c1).ok


def test_a_certificate_that_proves_nothing_is_not_proven(cases):
    """Zero box multipliers (``rho = 1``: no bound on the set), a basis that leaves out a
    direction the set depends on, multipliers scaled down."""
    for args in cases:
        cert = polytope_certificate(*args)
        for bad in (_replace(cert, box=np.zeros_like(cert.box)),
                    _replace(cert, invariance=0.5 * np.asarray(cert.invariance))):
            rep = check_polytope_certificate(*args, bad)
            assert not rep.ok
        W = np.array(cert.basis)[:, :1]
        rep = check_polytope_certificate(*args, _replace(cert, basis=W,
                                                         box=np.array(cert.box)[[0, -1]]))
        assert not rep.ok and rep.invariance_margin == np.inf


def test_an_empty_set_is_never_proven():
    """``h < 0`` on a row: the origin is outside (every bound would hold on an empty set)."""
    poly, A, K, lo, hi = _cylinder_case()
    cert = polytope_certificate(poly, A, K, lo, hi)
    h = np.array(poly.h)
    h[0] = -1e-3
    assert not check_polytope_certificate(Polytope(H=poly.H, h=h), A, K, lo, hi, cert).ok


def test_the_stored_form_is_checked_when_read():
    poly, A, K, lo, hi = _cylinder_case()
    data = polytope_certificate(poly, A, K, lo, hi).to_dict()
    for field, change in (('box', {'index': [0, 0], 'value': [1.0, 2.0]}),
                          ('box', {'index': [10 ** 6], 'value': [1.0]}),
                          ('invariance', {'shape': [3]}),
                          ('basis', {'value': 'x'})):
        bad = json.loads(json.dumps(data))
        bad[field].update(change)
        with pytest.raises(ModelError, match=f'certificate.{field}'):
            PolytopeCertificate.from_dict(bad)
    with pytest.raises(ModelError, match='certificate.admissibility'):
        PolytopeCertificate.from_dict({k: v for k, v in data.items() if k != 'admissibility'})


def _elongated_case(extent: float = 1e6):
    """A bounded maximal invariant set that is long along a direction the input barely
    sees (``K`` has ``1/extent`` there, the mode decays at 0.999), in rotated coordinates, so
    the LPs' column scaling cannot shorten it: the envelope's terminal sets at high speed
    look like this."""
    rng = np.random.default_rng(1)
    n = 4
    A0 = np.diag([0.5, 0.6, 0.7, 0.999])
    A0[0, 1] = 0.2
    K0 = np.array([[0.8, -0.3, 0.2, 1.0 / extent]])
    T, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A, K = T @ A0 @ T.T, K0 @ T.T
    return maximal_invariant_set(A, K, LO, HI), A, K, LO, HI


def test_polished_multipliers_solve_their_equations_on_the_lp_support():
    """For the LPs ``max c'x s.t. H x <= h`` of an elongated set (``c`` the rows of
    ``H A_K`` and ``+-K``), the duals ``y`` of scipy's linprog (HiGHS) polished: ``v >= 0``
    on the support of ``y``, ``H'v = c`` to round-off (relative to ``|c| + |v|'|H|``, where
    HiGHS leaves more) and ``v'h`` the LP's maximum."""
    from scipy.optimize import linprog
    poly, A, K, _, _ = _elongated_case()
    H, h = np.asarray(poly.H), np.asarray(poly.h)
    worst_raw, worst = 0.0, 0.0
    for c in np.vstack([H @ A, K, -K]):
        lp = linprog(-c, A_ub=H, b_ub=h, bounds=(None, None), method='highs')
        assert lp.status == 0
        y = np.maximum(-lp.ineqlin.marginals, 0.0)
        v = invariant.polish_multipliers(H, c, y)
        scale = np.abs(c).sum() + (v @ np.abs(H)).sum()
        worst_raw = max(worst_raw, float(np.abs(c - y @ H).sum() / scale))
        worst = max(worst, float(np.abs(c - v @ H).sum() / scale))
        assert np.all(v >= 0)
        assert set(np.flatnonzero(v)) <= set(np.flatnonzero(y))
        assert v @ h == pytest.approx(-lp.fun, rel=1e-9, abs=1e-12)
    assert worst <= 1e-11
    assert worst_raw > 10 * worst      # the LP's own duals did leave a residual to polish


def test_an_elongated_set_is_proven_by_its_polished_certificate(monkeypatch):
    """The LP duals as HiGHS gives them leave a residual that, times the set's extent,
    exceeds CHECK_TOL: that certificate proves nothing, the polished one proves what the
    LP check accepts."""
    args = _elongated_case()
    lp = check_polytope_invariance(*args)
    rep = check_polytope_certificate(*args, _round_trip(polytope_certificate(*args)))
    assert lp.ok and rep.ok
    assert lp.invariance_margin <= rep.invariance_margin <= invariant.CHECK_TOL
    assert lp.admissibility_margin <= rep.admissibility_margin <= invariant.CHECK_TOL
    monkeypatch.setattr(invariant, 'polish_multipliers', lambda F, c, y: y)
    assert not check_polytope_certificate(*args, _round_trip(polytope_certificate(*args))).ok


def test_polishing_keeps_multipliers_it_cannot_improve():
    """Exact multipliers come back as they are; an empty support too."""
    F = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    y = np.array([2.0, 3.0, 0.0])
    assert invariant.polish_multipliers(F, y @ F, y) is y
    zero = np.zeros(3)
    assert invariant.polish_multipliers(F, np.array([1.0, 1.0]), zero) is zero


# ----------------------------------------------------------------------- the design
def _count_lps(monkeypatch) -> list:
    calls = []
    real = invariant.linprog

    def counting(*args, **kw):
        calls.append(1)
        return real(*args, **kw)
    monkeypatch.setattr(invariant, 'linprog', counting)
    return calls


def _no_lps(monkeypatch):
    def refuse(*args, **kw):
        raise AssertionError('an LP where the certificate should have done')
    monkeypatch.setattr(invariant, 'linprog', refuse)


def test_from_terminal_uses_a_certificate_and_falls_back_on_a_bad_one(monkeypatch):
    ex = load_academic()
    d = ex.design()
    AK = d.terminal.closed_loop(d.reform)
    p = ex.problem
    certs = [polytope_certificate(s, AK[j], d.terminal.K[j], p.u_lower[j], p.u_upper[j])
             for j, s in enumerate(d.sets)]
    with monkeypatch.context() as m:
        _no_lps(m)
        fast = DnCDesign.from_terminal(p, d.reform, d.terminal, d.sets, certs)
    assert all(r.ok for r in fast.set_reports)
    # missing, malformed, negative: those sets go to the LPs, and still load
    bad = [None, _replace(certs[1], box=np.array(certs[1].box)[:-1]),
           _replace(certs[2], invariance=-np.asarray(certs[2].invariance))]
    calls = _count_lps(monkeypatch)
    slow = DnCDesign.from_terminal(p, d.reform, d.terminal, d.sets, bad)
    assert all(r.ok for r in slow.set_reports) and len(calls) > 0
    with pytest.raises(ModelError, match='certificates'):
        DnCDesign.from_terminal(p, d.reform, d.terminal, d.sets, certs[:2])
    with pytest.raises(ModelError, match='certificates'):
        DnCDesign.from_terminal(p, d.reform, d.terminal, None, certs)


# ----------------------------------------------------------------------- the cache
def _tiny():
    return random_problem(1, M=2)


ONES = [1.0, 1.0]


def _stored(tmp_path):
    p = _tiny()
    build_cached(p, ONES, ONES, cache_dir=tmp_path)
    path = cache_path(p, ONES, ONES, cache_dir=tmp_path)
    return p, path, json.loads(path.read_text())


def test_a_stored_design_loads_without_an_lp(monkeypatch, tmp_path):
    p, path, data = _stored(tmp_path)
    assert all('certificate' in s for s in data['terminal_sets'])
    _no_lps(monkeypatch)
    d = load_stored(p, Reformulation.of(p), path)
    assert d is not None and 'cached, re-certified' in d.terminal.method
    assert all(r.ok for r in d.set_reports)
    # build_cached with the path given computes no key
    monkeypatch.setattr('dnc_mpc_ros.core.design_cache.design_key',
                        lambda *a, **k: pytest.fail('key computed again'))
    assert 'cached' in build_cached(p, ONES, ONES, path=path).terminal.method


def test_an_entry_without_certificates_still_loads_by_lp(monkeypatch, tmp_path):
    p, path, data = _stored(tmp_path)
    for s in data['terminal_sets']:
        del s['certificate']
    path.write_text(json.dumps(data))
    calls = _count_lps(monkeypatch)
    d = load_stored(p, Reformulation.of(p), path)
    assert d is not None and len(calls) > 0


@pytest.mark.parametrize('tamper', ['scale', 'negative', 'garbage', 'shape'])
def test_a_tampered_certificate_falls_back_to_the_lp(monkeypatch, tmp_path, tamper):
    p, path, data = _stored(tmp_path)
    cert = data['terminal_sets'][0]['certificate']
    if tamper == 'scale':
        cert['invariance']['value'] = [0.5 * v for v in cert['invariance']['value']]
    elif tamper == 'negative':
        cert['box']['value'][0] = -abs(cert['box']['value'][0])
    elif tamper == 'garbage':
        cert['box']['index'] = 'none'
    else:
        cert['invariance']['shape'][0] += 1
    path.write_text(json.dumps(data))
    calls = _count_lps(monkeypatch)
    d = load_stored(p, Reformulation.of(p), path)
    assert d is not None and all(r.ok for r in d.set_reports)   # the LPs prove the set
    assert len(calls) > 0


def test_a_tampered_set_is_not_loaded_whatever_its_certificate(tmp_path):
    """A set shrunk on a row so that it is no longer invariant, with the stored multipliers
    (or them scaled to fit the new bounds): the LPs refuse it, so the entry is not used."""
    p, path, data = _stored(tmp_path)
    r = Reformulation.of(p)
    design = load_stored(p, r, path)
    AK = design.terminal.closed_loop(r)
    entry = data['terminal_sets'][0]
    poly = design.sets[0]
    for row in range(poly.n_facets):
        h = np.array(poly.h)
        h[row] *= 0.5
        if not check_polytope_invariance(Polytope(H=poly.H, h=h), AK[0], design.terminal.K[0],
                                         p.u_lower[0], p.u_upper[0]).ok:
            break
    else:
        pytest.fail('no row whose shrinking breaks invariance')
    for scale in (1.0, 0.5):
        tampered = json.loads(json.dumps(data))
        t = tampered['terminal_sets'][0]
        t['h'] = h.tolist()
        for field in ('invariance', 'admissibility', 'box'):
            t['certificate'][field]['value'] = [scale * v for v in
                                                entry['certificate'][field]['value']]
        path.write_text(json.dumps(tampered))
        assert load_stored(p, r, path) is None


def test_the_key_prints_twelve_significant_digits():
    p = _tiny()
    base = design_key(p, ONES, ONES, 'lmi', 'closest')
    for rel, same in ((1e-14, True), (1e-10, False)):
        moved = [1.0 + rel, 1.0]
        assert (design_key(p, moved, ONES, 'lmi', 'closest') == base) is same
    assert design_key(p, [1e-30, 1.0], ONES, 'lmi', 'closest') != \
        design_key(p, [2e-30, 1.0], ONES, 'lmi', 'closest')


# ----------------------------------------------------------------------- the vehicle
@pytest.mark.slow
def test_the_vehicle_design_loads_by_certificate_and_computes_its_key_once(monkeypatch,
                                                                            tmp_path):
    """The vehicle's terminal sets are cylinders (``(A_K, K)`` observes 3 of 16 virtual
    states); their certificates prove them on their rows' span, and a warm start runs no
    LP and computes the cache key once."""
    import dnc_mpc_ros.core.design_cache as design_cache
    from dnc_mpc_ros.runner.inprocess import vehicle_linear_model
    from dnc_mpc_ros.vehicle_control.controller import VehicleController, load_controller_config
    _, _, lm = vehicle_linear_model(0.1)
    cfg = load_controller_config()
    first = VehicleController(lm, cfg, cache_dir=tmp_path)
    d = first.design
    AK = d.terminal.closed_loop(d.reform)
    for j, poly in enumerate(d.sets):
        args = (poly, AK[j], d.terminal.K[j], d.problem.u_lower[j], d.problem.u_upper[j])
        cert = _round_trip(polytope_certificate(*args))
        assert cert.basis.shape[1] < poly.dim
        _assert_agrees(args, cert)
    keys = []
    real_key = design_cache.design_key
    monkeypatch.setattr(design_cache, 'design_key', lambda *a, **k: keys.append(1)
                        or real_key(*a, **k))
    _no_lps(monkeypatch)
    again = VehicleController(lm, cfg, cache_dir=tmp_path)
    assert 'cached, re-certified' in again.design.terminal.method and len(keys) == 1
    assert again.design_path == first.design_path
