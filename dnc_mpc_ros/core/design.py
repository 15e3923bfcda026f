"""A complete D&C design: reformulation, terminal ingredients, terminal sets, predictions.

Built once (design time, may use cvxpy and LPs); every solver then only does matrix-vector
work per sample.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dnc_mpc_ros.errors import DesignError, ModelError
from dnc_mpc_ros.core.invariant import (
    InvarianceReport,
    Polytope,
    PolytopeCertificate,
    check_ball_invariance,
    check_polytope_certificate,
    check_polytope_invariance,
    terminal_polytope,
)
from dnc_mpc_ros.core.model import DistributedProblem, check_index
from dnc_mpc_ros.core.prediction import Prediction, stacked_weight
from dnc_mpc_ros.core.terminal.certificate import TerminalDesign
from dnc_mpc_ros.core.terminal.fallback import design_terminal
from dnc_mpc_ros.core.transform import Reformulation


@dataclass(frozen=True)
class DnCDesign:
    """Everything the controllers need, computed once.

    Attributes:
        problem: the distributed problem (Section 2).
        reform: the transformation and reformulated weights (Section 3).
        terminal: gains ``K_j`` and weights ``P_i`` with their certificate (Section 4).
        sets: the terminal polytope ``Xbar_T^j`` of each virtual subsystem.
        set_reports: the invariance check of each polytope (by LP, or for a stored set
            by its certificate; then the margins are upper bounds of the LP's).
        predictions: ``Prediction`` of each virtual subsystem eq. (12) ``nominal``.
    """

    problem: DistributedProblem
    reform: Reformulation
    terminal: TerminalDesign
    sets: tuple[Polytope, ...]
    set_reports: tuple[InvarianceReport, ...]
    predictions: tuple[Prediction, ...]

    @classmethod
    def build(cls, problem: DistributedProblem, QL: Sequence, RL: Sequence,
              method: str = 'lmi', objective: str = 'closest', fallback: bool = True,
              structure: str = 'auto', memory_limit: float | None = None) -> 'DnCDesign':
        """Design with the fallback chain of :func:`~dnc_mpc_ros.core.terminal.design_terminal`
        (``terminal.method`` / ``terminal.info['route']`` say which route produced it;
        ``memory_limit`` in bytes caps each SDP route's estimated memory, see there).

        ModelError naming the argument: ``problem`` a DistributedProblem, ``QL`` (``Q_L``)
        and ``RL`` (``R_L``) one weight per virtual subsystem (shapes are checked by
        :func:`.terminal.terminal_gains`)."""
        if not isinstance(problem, DistributedProblem):
            raise ModelError('problem', f'expected a DistributedProblem, got '
                                        f'{type(problem).__name__}')
        for name, seq in (('Q_L', QL), ('R_L', RL)):
            try:
                count = len(seq)
            except TypeError as exc:
                raise ModelError(name, 'must be a sequence, one weight per virtual '
                                       'subsystem') from exc
            if count != problem.M:
                raise ModelError(name, f'needs one weight per virtual subsystem '
                                       f'({problem.M}), got {count}')
        reform = Reformulation.of(problem)
        terminal = design_terminal(problem, reform, QL, RL, method=method, objective=objective,
                                   fallback=fallback, structure=structure,
                                   memory_limit=memory_limit)
        return cls.from_terminal(problem, reform, terminal)

    @classmethod
    def from_terminal(cls, problem: DistributedProblem, reform: Reformulation,
                      terminal: TerminalDesign, sets: Sequence[Polytope] | None = None,
                      certificates: Sequence[PolytopeCertificate | None] | None = None
                      ) -> 'DnCDesign':
        """The design of ``terminal``: its terminal sets made
        (:func:`~dnc_mpc_ros.core.invariant.terminal_polytope`) or, given as ``sets``, proven
        invariant and admissible; DesignError when one is not.

        ``certificates`` (with ``sets`` only; one per set, None for none): the multipliers
        of :func:`~dnc_mpc_ros.core.invariant.check_polytope_certificate`, a proof in numpy
        without LPs. A set whose certificate is missing or does not prove it (wrong,
        malformed, for another set) is checked by LP
        (:func:`~dnc_mpc_ros.core.invariant.check_polytope_invariance`) instead, so a
        certificate can spare the LPs but never admit a set they refuse."""
        AK = terminal.closed_loop(reform)
        if sets is not None and len(sets) != problem.M:
            raise ModelError('sets', f'needs one polytope per virtual subsystem '
                                     f'({problem.M}), got {len(sets)}')
        if certificates is not None:
            if sets is None:
                raise ModelError('certificates', 'prove given sets: pass them as sets')
            if len(certificates) != problem.M:
                raise ModelError('certificates', f'needs one entry (or None) per virtual '
                                                 f'subsystem ({problem.M}), got '
                                                 f'{len(certificates)}')
        if sets is None:
            made = []
            for j in range(problem.M):
                try:
                    made.append(terminal_polytope(AK[j], terminal.K[j], problem.u_lower[j],
                                                  problem.u_upper[j]))
                except DesignError as exc:
                    raise DesignError(f'terminal set of virtual subsystem {j}: {exc}') from exc
            sets = [poly for poly, _ in made]
            reports = tuple(rep for _, rep in made)
        else:
            reports = []
            for j in range(problem.M):
                args = (sets[j], AK[j], terminal.K[j], problem.u_lower[j], problem.u_upper[j])
                rep = None
                if certificates is not None and certificates[j] is not None:
                    try:
                        rep = check_polytope_certificate(*args, certificates[j])
                    except ModelError:
                        rep = None   # a malformed certificate proves nothing: the LPs decide
                if rep is None or not rep.ok:
                    rep = check_polytope_invariance(*args)
                reports.append(rep)
            reports = tuple(reports)
        for j, rep in enumerate(reports):
            if not rep.ok:
                raise DesignError(f'terminal set of virtual subsystem {j} is not positively '
                                  f'invariant and admissible: {rep.to_dict()}')
        preds = tuple(Prediction.of(reform.Abar[j], reform.Btilde[j], problem.N)
                      for j in range(problem.M))
        return cls(problem=problem, reform=reform, terminal=terminal, sets=tuple(sets),
                   set_reports=reports, predictions=preds)

    # ----------------------------------------------------------------- helpers
    @property
    def M(self) -> int:
        return self.problem.M

    @property
    def N(self) -> int:
        return self.problem.N

    def stacked_Q(self, j: int, l: int, modified: bool = False) -> np.ndarray:
        """``blkdiag(Qbar_jl x N, Pbar_jl)``; zero for ``j != l`` when ``modified``
        (the weights of eq. (30) ``modcent``)."""
        j, l = check_index(j, 'j', self.M), check_index(l, 'l', self.M)
        r = self.reform
        Qjl = r.partition(r.Qbar, j, l)
        Pjl = r.partition(self.terminal.Pbar, j, l)
        if modified and j != l:
            Qjl, Pjl = np.zeros_like(Qjl), np.zeros_like(Pjl)
        return stacked_weight(Qjl, Pjl, self.N)

    def stacked_R(self, j: int) -> np.ndarray:
        """``blkdiag(rho_j R_j x N)``."""
        return np.kron(np.eye(self.N), self.reform.R[j])

    def ball_reports(self, radius: float = 1.0) -> tuple[InvarianceReport, ...]:
        """Check the paper's claim that the unit ball is invariant for every ``Abar_Kj``."""
        AK = self.terminal.closed_loop(self.reform)
        return tuple(check_ball_invariance(AK[j], self.terminal.K[j], self.problem.u_lower[j],
                                           self.problem.u_upper[j], radius)
                     for j in range(self.M))

    def info_share(self) -> tuple[float, ...]:
        """Share of the plant-wide state node ``j`` needs without iterations: ``nbar_j / nhat``."""
        return tuple(float(v) / self.problem.n_total for v in self.problem.n_virtual)

    def to_dict(self) -> dict:
        """The whole design, JSON-able, so others can check it."""
        t = self.terminal
        return {
            'method': t.method,
            'route': t.info.get('route', t.method),
            'requested': t.info.get('requested', t.info.get('route', t.method)),
            'K': [k.tolist() for k in t.K],
            'P': [p.tolist() for p in t.P],
            'Phat_norm': float(np.linalg.norm(t.Phat)),
            'Pbar_minus_Phat_fro': float(np.linalg.norm(t.Pbar - t.Phat)),
            'certificate': t.certificate.to_dict(),
            'terminal_sets': [dict(s.to_dict(), n_facets=s.n_facets) for s in self.sets],
            'terminal_set_checks': [r.to_dict() for r in self.set_reports],
            'unit_ball_checks': [r.to_dict() for r in self.ball_reports()],
            'info': t.info,
        }
