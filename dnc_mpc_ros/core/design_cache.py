"""A file cache of terminal designs: the SDP of eq. (24) ``requirement1`` is the slow part of a
design (seconds for the vehicle), and every node of a run designs the same thing.

The key is a SHA-256 of the problem (every matrix, the outputs ``C`` included, printed to 12
digits), the LQR weights and the requested method, objective and fallback; the entry records
the route of the fallback chain that actually produced the design (``method``,
``info['route']``), so a design requested as ``lmi/closest`` may be stored as
``lmi/min_trace``, and says so.
A cached design is never trusted: its ``P_i`` are re-certified in numpy
(:func:`~dnc_mpc_ros.core.terminal.design_from_P`) and its polytopes re-proven
(:meth:`DnCDesign.from_terminal`): each set is stored with the LP-duality multipliers that
prove it invariant and admissible in numpy
(:func:`~dnc_mpc_ros.core.invariant.check_polytope_certificate`, no LP); a set without them
(an older entry) or whose multipliers prove nothing is checked by LP; a cached entry that
fails is recomputed.
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from dnc_mpc_ros.errors import DesignError
from dnc_mpc_ros.core.design import DnCDesign
from dnc_mpc_ros.core.invariant import (Polytope, PolytopeCertificate,
                                        check_polytope_certificate, polytope_certificate)
from dnc_mpc_ros.core.model import DistributedProblem
from dnc_mpc_ros.core.terminal.certificate import design_from_P
from dnc_mpc_ros.core.terminal.fallback import design_terminal
from dnc_mpc_ros.core.transform import Reformulation
from dnc_mpc_ros.arrays import frozen_array


def default_cache_dir() -> Path:
    """``$DNC_MPC_CACHE_DIR``, else ``~/.cache/dnc_mpc_ros``."""
    env = os.environ.get('DNC_MPC_CACHE_DIR')
    return Path(env) if env else Path.home() / '.cache' / 'dnc_mpc_ros'


def design_key(problem: DistributedProblem, QL: Sequence, RL: Sequence, method: str,
               objective: str, fallback: bool = True) -> str:
    """The cache key of a design request: 32 hex digits of a SHA-256 of the problem's
    matrices (``A``, ``B``, ``C``, ``Q``, ``R``, the input bounds, ``rho``: each array's
    shape, then every entry to 12 significant digits, ``'%.11e'``), ``Q_L``, ``R_L``, ``N``,
    ``method``, ``objective`` and, without ``fallback``, ``strict``. It hashes the inputs
    only, not the code (no module's source or path): a design stored by another version of
    the code is used while it passes the re-certification of :func:`load_stored`.

    ``'%.11e'`` is Python's correctly rounded formatting of a double, the same on every
    platform (``nan``, ``inf`` and ``-0`` included), and some 100 times faster than
    ``np.array2string``; keys from before it (which printed with ``array2string``) differ,
    so those stored designs are no longer found (and designed again)."""
    h = hashlib.sha256()

    def add(a) -> None:
        arr = np.asarray(a, dtype=float)
        h.update(f'{arr.shape}['.encode())
        h.update(','.join(['%.11e' % v for v in arr.ravel().tolist()]).encode())
        h.update(b']')
    for row in problem.A:
        for a in row:
            add(a)
    for row in problem.B:
        for b in row:
            add(b)
    h.update(b'C' if problem.C is not None else b'-')
    for row in problem.C or ():
        for c in row:
            add(c)
    for seq in (problem.Q, problem.R, problem.u_lower, problem.u_upper, QL, RL):
        for a in seq:
            add(a)
    add(problem.rho)
    # without the fallback chain only the requested route may produce the design
    h.update(f'{problem.N}|{method}|{objective}{"" if fallback else "|strict"}'.encode())
    return h.hexdigest()[:32]


def cache_path(problem: DistributedProblem, QL: Sequence, RL: Sequence, method: str = 'lmi',
               objective: str = 'closest', cache_dir: Path | None = None,
               fallback: bool = True) -> Path:
    """Where the design of this problem is stored."""
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    key = design_key(problem, QL, RL, method, objective, fallback)
    return cache_dir / f'design_{key}.json'


#: most designs kept in a cache directory: storing one more drops the least recently used
#: (never one that an envelope manifest there refers to)
MAX_STORED_DESIGNS = 256


def prune_stored(cache_dir: Path, keep: int = MAX_STORED_DESIGNS) -> list[Path]:
    """Keep the ``keep`` most recently used ``design_*.json`` of ``cache_dir`` that no
    ``envelope_*.json`` there names, and remove the others (with their locks); designs an
    envelope names are never removed and not counted. Use is the file's modification time
    (:func:`load_stored` touches it). The files removed, oldest last."""
    cache_dir = Path(cache_dir)
    spared: set[str] = set()
    for manifest in cache_dir.glob('envelope_*.json'):
        try:
            points = json.loads(manifest.read_text()).get('points', [])
            spared.update(str(pt.get('design_file', '')) for pt in points)
        except (OSError, ValueError, AttributeError):
            continue
    entries = []
    for path in cache_dir.glob('design_*.json'):
        if path.name in spared:
            continue
        try:
            entries.append((path.stat().st_mtime_ns, path.name, path))
        except OSError:
            continue
    entries.sort(reverse=True)
    removed = []
    for _, _, path in entries[max(0, keep):]:
        for victim in (path, path.with_suffix('.lock')):
            with contextlib.suppress(OSError):
                victim.unlink()
        removed.append(path)
    return removed


#: longest wait for another process's design of the same problem, s; then design here too
LOCK_WAIT_S = 300.0
_LOCK_POLL_S = 0.05


@contextlib.contextmanager
def design_lock(path: Path, wait_s: float = LOCK_WAIT_S):
    """An exclusive lock per design (``<path>.lock``, ``flock``): the first process designs,
    the others wait and then load its stored design instead of repeating the SDP. The lock
    dies with its process (no stale lock); a cache that cannot be locked (read-only, a file
    system without locks) or a wait longer than ``wait_s`` means designing without it."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(path.with_suffix('.lock'), 'a+')  # noqa: SIM115
    except OSError:
        yield
        return
    locked = False
    try:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                locked = True
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    break
                time.sleep(_LOCK_POLL_S)
            except OSError:   # no locks on this file system
                break
        yield
    finally:
        if locked:
            fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


def build_cached(problem: DistributedProblem, QL: Sequence, RL: Sequence, method: str = 'lmi',
                 objective: str = 'closest', cache_dir: Path | None = None,
                 fallback: bool = True, path: Path | None = None) -> DnCDesign:
    """:meth:`DnCDesign.build`, reusing a verified stored design when there is one.

    Processes designing the same problem at once take turns (a file lock): the first solves
    and stores, the others load and re-certify what it stored. ``path``: the entry's file
    when the caller has it already (:func:`cache_path` of the same arguments; it is not
    recomputed, so it must be that one), else computed here.
    """
    if path is None:
        path = cache_path(problem, QL, RL, method, objective, cache_dir, fallback)
    path = Path(path)
    reform = Reformulation.of(problem)
    design = load_stored(problem, reform, path)     # the common case: no lock needed
    if design is not None:
        return design
    with design_lock(path):
        # another process may have stored it while this one waited for the lock
        return load_stored(problem, reform, path) or _design_and_store(
            problem, reform, QL, RL, method, objective, path, fallback)


def load_stored(problem: DistributedProblem, reform: Reformulation,
                path: Path) -> DnCDesign | None:
    """The stored design at ``path``, re-certified (``P_i`` in numpy, each polytope by its
    stored certificate in numpy, else by LP); None when there is none or it fails (stale or
    corrupt)."""
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        terminal = design_from_P(problem, reform, [np.asarray(k) for k in data['K']],
                                 [np.asarray(p) for p in data['P']],
                                 method=data['method'] + ' (cached, re-certified)',
                                 info=dict(data.get('info', {}), cached=True))
        sets = [Polytope(H=frozen_array(s['H']), h=frozen_array(s['h']),
                         kind=s.get('kind', 'maximal'))
                for s in data['terminal_sets']]
        certificates = [_stored_certificate(s) for s in data['terminal_sets']]
        design = DnCDesign.from_terminal(problem, reform, terminal, sets, certificates)
    except (DesignError, KeyError, ValueError, TypeError):
        return None
    with contextlib.suppress(OSError):
        os.utime(path)       # used now: the last to go when the store is pruned
    return design


def _stored_certificate(entry: dict) -> PolytopeCertificate | None:
    """The certificate stored with a terminal set; None when there is none or it is
    malformed (then the set is checked by LP)."""
    if 'certificate' not in entry:
        return None
    try:
        return PolytopeCertificate.from_dict(entry['certificate'])
    except (ValueError, TypeError):
        return None


def _design_and_store(problem: DistributedProblem, reform: Reformulation, QL: Sequence,
                      RL: Sequence, method: str, objective: str, path: Path,
                      fallback: bool = True) -> DnCDesign:
    cache_dir = path.parent
    terminal = design_terminal(problem, reform, QL, RL, method=method, objective=objective,
                               fallback=fallback)
    design = DnCDesign.from_terminal(problem, reform, terminal)
    sets = [s.to_dict() for s in design.sets]
    for entry, cert in zip(sets, _certificates(design)):
        if cert is not None:
            entry['certificate'] = cert.to_dict()
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        info = {k: terminal.info[k] for k in ('route', 'requested', 'attempts', 'fallback')
                if k in terminal.info}
        payload = {'method': terminal.method, 'info': info,
                   'K': [k.tolist() for k in terminal.K],
                   'P': [p.tolist() for p in terminal.P],
                   'terminal_sets': sets}
        fd, tmp = tempfile.mkstemp(dir=cache_dir, suffix='.tmp')
        try:
            with os.fdopen(fd, 'w') as fh:
                json.dump(payload, fh)
            os.replace(tmp, path)   # atomic: concurrent nodes never read half a file
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        prune_stored(cache_dir)
    except OSError:
        pass  # a read-only home is no reason to fail a design
    return design


def _certificates(design: DnCDesign) -> list[PolytopeCertificate | None]:
    """The LP-duality certificate of each terminal set (its LPs' duals, see
    :func:`~dnc_mpc_ros.core.invariant.polytope_certificate`) when it proves the set in numpy
    as stored, i.e. after a JSON round trip; else None (that set is checked by LP when
    loaded)."""
    p, t = design.problem, design.terminal
    AK = t.closed_loop(design.reform)
    out = []
    for j, poly in enumerate(design.sets):
        args = (poly, AK[j], t.K[j], p.u_lower[j], p.u_upper[j])
        try:
            cert = polytope_certificate(*args)
            if cert is not None:
                cert = PolytopeCertificate.from_dict(json.loads(json.dumps(cert.to_dict())))
                if not check_polytope_certificate(*args, cert).ok:
                    cert = None
        except (DesignError, ValueError):
            cert = None
        out.append(cert)
    return out
