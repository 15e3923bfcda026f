"""The vehicle's distributed controller (no rclpy): configuration, design, attribution.

:class:`VehicleController` builds, once, from the simulator's linear model (``A_d``, ``B_d``,
``x_ss``, ``u_ss``): the distributed structure (:mod:`.structure`), the D&C design with
certified terminal ingredients (:class:`~dnc_mpc_ros.core.design.DnCDesign`) and the
attribution of the measured deviation to the nodes' virtual states ``xbar_j``.

Attribution (the ``x_ij`` are virtual, so each node must reconstruct its ``xbar_j``):

- ``'kalman'``: a steady-state Kalman filter per subsystem ``i`` (decentralized estimation,
  assumption A3) on ``x_i+ = A_i x_i + sum_j Bbar_ij u_j``, ``y_i = C_i x_i`` with the applied
  torques from the bus as known inputs. The gain of filter ``i`` couples its blocks, so the
  filters cannot be split by input: every node runs all four (from bus data only) and takes
  its ``xbar_j``; the work is repeated per node (small: 16 states per filter).
- ``'equal'`` and ``'value_optimal'``: split the measured deviation every sample,
  ``dx = sum_j V_j a_j`` (``a_j``: coordinates of input ``j``'s controllable subspace),
  minimizing ``sum_j a_j' Pi_j a_j``. With ``Pi_j = I`` this is the equal (minimum-norm)
  split; with ``Pi_j = E_j' S_j E_j``, ``S_j`` the unconstrained value matrix of node ``j``'s
  eq. (25) ``local`` problem, it minimizes the sum of the nodes' local value functions. Either way
  ``a_j = Pi_j^-1 V_j' (sum_l V_l Pi_l^-1 V_l')^-1 dx``, a fixed linear map computed once
  (for ``V_j = I`` it is ``Pi_j^-1 (sum_l Pi_l^-1)^-1 dx``); each node applies its
  own row block.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.linalg import solve_discrete_are

from dnc_mpc_ros.core.design import DnCDesign
from dnc_mpc_ros.core.design_cache import build_cached, cache_path, load_stored
from dnc_mpc_ros.core.transform import Reformulation
from dnc_mpc_ros.core.qp_backends import BACKENDS
from dnc_mpc_ros.core.solvers import SolverSettings
from dnc_mpc_ros.errors import ConfigError, DesignError, ModelError
from dnc_mpc_ros.paths import config_file
from dnc_mpc_ros.settings import ros_parameters
from dnc_mpc_ros.vehicle_control.structure import REALIZATION_TOL, VehicleStructure, output_matrix

ATTRIBUTIONS = ('value_optimal', 'equal', 'kalman')


@dataclass(frozen=True)
class ControllerConfig:
    """The parameters of ``config/controller.yaml`` (see the comments there for units)."""

    horizon: int = 8
    torque_limit: float = 400.0
    outputs: tuple[str, ...] = ('V', 'beta', 'yaw_rate', 'w')
    output_weights: tuple[float, ...] = (1.0, 1000.0, 100.0, 0.01)
    input_weight: float = 1e-4
    rho: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    terminal_lqr_q: float = 1.0
    terminal_lqr_r: float = 1e-2
    terminal_design: str = 'lmi'
    design_fallback: bool = True
    realization_tol: float = REALIZATION_TOL
    attribution: str = 'value_optimal'
    kalman_process_noise: float = 1e-2
    kalman_measurement_noise: float = 1e-4
    # physical ranges of the inputs: anything outside is rejected like NaN
    plausible_speed: tuple[float, ...] = (0.0, 100.0)
    plausible_sideslip: tuple[float, ...] = (-1.5708, 1.5708)
    plausible_yaw_rate: tuple[float, ...] = (-10.0, 10.0)
    plausible_wheel_speed: tuple[float, ...] = (-400.0, 400.0)
    plausible_model_entry: float = 1e3
    plausible_spectral_radius: float = 1.5
    plausible_sample_time: tuple[float, ...] = (1e-3, 1.0)
    # the QP solver of every node's condensed QPs: 'daqp' (dense active set) or 'osqp'
    qp_backend: str = 'daqp'

    @property
    def solver_settings(self) -> SolverSettings:
        """The :class:`~dnc_mpc_ros.core.solvers.SolverSettings` of the nodes' QPs."""
        return SolverSettings(qp_backend=self.qp_backend)

    @classmethod
    def from_mapping(cls, params: dict, label: str = 'controller.yaml') -> 'ControllerConfig':
        known = set(cls.__dataclass_fields__)
        kw = {}
        for key, value in params.items():
            if key not in known:
                continue  # node-specific parameters (wheel, mode, ...) live beside these
            default = cls.__dataclass_fields__[key].default
            if isinstance(default, tuple):
                value = tuple(value)
            kw[key] = value
        cfg = cls(**kw)
        cfg.validate(label)
        return cfg

    def validate(self, label: str = 'controller') -> None:
        def bad(field: str, why: str):
            raise ConfigError(f'{label}: {field}', why)
        if not isinstance(self.horizon, int) or self.horizon < 1:
            bad('horizon', f'must be a positive integer, got {self.horizon!r}')
        if not (np.isfinite(self.torque_limit) and self.torque_limit > 0):
            bad('torque_limit', f'must be positive, got {self.torque_limit!r}')
        if len(self.output_weights) != len(self.outputs):
            bad('output_weights', f'needs one weight per output {self.outputs}')
        if any((not np.isfinite(w)) or w < 0 for w in self.output_weights):
            bad('output_weights', f'must be finite and >= 0, got {self.output_weights}')
        if not (np.isfinite(self.input_weight) and self.input_weight > 0):
            bad('input_weight', f'must be positive, got {self.input_weight!r}')
        if len(self.rho) != 4 or any((not np.isfinite(r)) or r <= 0 for r in self.rho):
            bad('rho', f'needs 4 positive weights, got {self.rho}')
        if self.attribution not in ATTRIBUTIONS:
            bad('attribution', f'must be one of {ATTRIBUTIONS}, got {self.attribution!r}')
        if self.qp_backend not in BACKENDS:
            bad('qp_backend', f'must be one of {BACKENDS}, got {self.qp_backend!r}')
        if self.terminal_design not in ('lmi', 'dd'):
            bad('terminal_design', f"must be 'lmi' or 'dd', got {self.terminal_design!r}")
        if not isinstance(self.design_fallback, bool):
            bad('design_fallback', f'must be true or false, got {self.design_fallback!r}')
        for f in ('plausible_speed', 'plausible_sideslip', 'plausible_yaw_rate',
                  'plausible_wheel_speed', 'plausible_sample_time'):
            v = getattr(self, f)
            if len(v) != 2 or not all(np.isfinite(v)) or not v[0] < v[1]:
                bad(f, f'must be [low, high] with low < high, got {list(v)}')
        for f in ('terminal_lqr_q', 'terminal_lqr_r', 'kalman_process_noise',
                  'kalman_measurement_noise', 'realization_tol', 'plausible_model_entry',
                  'plausible_spectral_radius'):
            v = getattr(self, f)
            if not (np.isfinite(v) and v > 0):
                bad(f, f'must be positive, got {v!r}')


def load_controller_config(path: str | Path | None = None, **overrides) -> ControllerConfig:
    """Read a ROS 2 params file (``/**: ros__parameters: ...``) into a ControllerConfig."""
    path = Path(path) if path is not None else config_file('controller.yaml')
    params = ros_parameters(path)
    params.update(overrides)
    return ControllerConfig.from_mapping(params, label=path.name)


@dataclass(frozen=True)
class LinearModelData:
    """What the simulator publishes on ``vehicle/linear_model/*``."""

    A_d: np.ndarray
    B_d: np.ndarray
    x_ss: np.ndarray
    u_ss: np.ndarray
    Ts: float

    def validate(self) -> None:
        for name, arr, shape in (('a_d', self.A_d, (7, 7)), ('b_d', self.B_d, (7, 4)),
                                 ('x_ss', self.x_ss, (7,)), ('u_ss', self.u_ss, (4,))):
            if np.shape(arr) != shape:
                raise ValueError(f'vehicle/linear_model/{name}: expected shape {shape}, got '
                                 f'{np.shape(arr)}')
            if not np.all(np.isfinite(arr)):
                raise ValueError(f'vehicle/linear_model/{name}: non-finite entries')
        if not (np.isfinite(self.Ts) and self.Ts > 0):
            raise ValueError(f'vehicle/linear_model/sample_time: must be positive, got {self.Ts}')

    def check_plausible(self, cfg: 'ControllerConfig') -> None:
        """Reject a model outside the physical ranges of ``cfg`` (``plausible_*``): entries of
        ``A_d``/``B_d`` beyond ``plausible_model_entry``, a spectral radius of ``A_d`` beyond
        ``plausible_spectral_radius``, a sample time or an operating point out of range.
        ValueError naming the topic."""
        self.validate()
        for name, arr in (('a_d', self.A_d), ('b_d', self.B_d)):
            worst = float(np.max(np.abs(arr)))
            if worst > cfg.plausible_model_entry:
                raise ValueError(f'vehicle/linear_model/{name}: entry of magnitude {worst:g} '
                                 f'beyond plausible_model_entry {cfg.plausible_model_entry:g}')
        rho = float(np.max(np.abs(np.linalg.eigvals(self.A_d))))
        if rho > cfg.plausible_spectral_radius:
            raise ValueError(f'vehicle/linear_model/a_d: spectral radius {rho:g} beyond '
                             f'plausible_spectral_radius {cfg.plausible_spectral_radius:g}')
        lo, hi = cfg.plausible_sample_time
        if not lo <= self.Ts <= hi:
            raise ValueError(f'vehicle/linear_model/sample_time: {self.Ts:g} s outside '
                             f'[{lo:g}, {hi:g}]')
        for i, (what, rng) in enumerate((('V', cfg.plausible_speed),
                                         ('beta', cfg.plausible_sideslip),
                                         ('yaw_rate', cfg.plausible_yaw_rate))):
            if not rng[0] <= self.x_ss[i] <= rng[1]:
                raise ValueError(f'vehicle/linear_model/x_ss: {what} = {self.x_ss[i]:g} '
                                 f'outside [{rng[0]:g}, {rng[1]:g}]')
        lo, hi = cfg.plausible_wheel_speed
        if np.any(self.x_ss[3:] < lo) or np.any(self.x_ss[3:] > hi):
            raise ValueError(f'vehicle/linear_model/x_ss: wheel speeds {self.x_ss[3:]} outside '
                             f'[{lo:g}, {hi:g}]')
        if np.any(np.abs(self.u_ss) >= cfg.torque_limit):
            raise ValueError(f'vehicle/linear_model/u_ss: {self.u_ss} not strictly inside '
                             f'+-{cfg.torque_limit:g} N m')


def local_value_matrix(design: DnCDesign, j: int) -> np.ndarray:
    """``S_j``: the unconstrained optimal value of node ``j``'s eq. (25) ``local`` problem is
    ``xbar_j' S_j xbar_j`` (``S_j = Phi' Qbb Phi - F' H^-1 F``)."""
    pred = design.predictions[j]
    Q = design.stacked_Q(j, j)
    H = pred.Gamma.T @ Q @ pred.Gamma + design.stacked_R(j)
    F = pred.Gamma.T @ Q @ pred.Phi
    S = pred.Phi.T @ Q @ pred.Phi - F.T @ np.linalg.solve(H, F)
    return 0.5 * (S + S.T)


class VehicleController:
    """The distributed vehicle controller, designed once from the linear model."""

    def __init__(self, lm: LinearModelData, config: ControllerConfig | None = None,
                 cache_dir: Path | None = None, use_cache: bool = True,
                 stored_only: bool = False):
        """``stored_only``: take the design from the store or raise DesignError (a stored
        envelope's points: never a silent re-design of a tampered entry)."""
        lm.validate()
        self.lm = lm
        self.config = cfg = config or load_controller_config()
        self.structure = st = VehicleStructure.build(lm.A_d, lm.B_d, cfg.outputs,
                                                     cfg.realization_tol)
        Qy = [np.diag(cfg.output_weights)] * st.M
        self.du_lower = -cfg.torque_limit - np.asarray(lm.u_ss)
        self.du_upper = cfg.torque_limit - np.asarray(lm.u_ss)
        if np.any(self.du_lower >= 0) or np.any(self.du_upper <= 0):
            raise ModelError('u_ss', f'steady-state torques {lm.u_ss} are not strictly inside '
                                     f'+-{cfg.torque_limit} N m')
        self.problem = st.problem(Qy, [cfg.input_weight] * st.M, cfg.rho, self.du_lower,
                                  self.du_upper, cfg.horizon)
        nbar = self.problem.n_virtual
        QL = [cfg.terminal_lqr_q * np.eye(n) for n in nbar]
        RL = [cfg.terminal_lqr_r] * st.M
        #: where the design of this model is stored (design_cache)
        self.design_path = cache_path(self.problem, QL, RL, method=cfg.terminal_design,
                                      cache_dir=cache_dir, fallback=cfg.design_fallback)
        if stored_only:
            self.design = load_stored(self.problem, Reformulation.of(self.problem),
                                      self.design_path)
            if self.design is None:
                raise DesignError(f'no stored design that re-certifies at {self.design_path}')
        elif use_cache:   # the SDP takes seconds; every node of a run designs the same thing
            self.design = build_cached(self.problem, QL, RL, method=cfg.terminal_design,
                                       cache_dir=cache_dir, fallback=cfg.design_fallback,
                                       path=self.design_path)   # the key once, not twice
        else:
            self.design = DnCDesign.build(self.problem, QL, RL, method=cfg.terminal_design,
                                          fallback=cfg.design_fallback)
        self.S = [local_value_matrix(self.design, j) for j in range(st.M)]
        self.split_maps = {'equal': self._split_maps(value_weighted=False),
                           'value_optimal': self._split_maps(value_weighted=True)}

    # ------------------------------------------------------------------ attribution
    def _split_maps(self, value_weighted: bool) -> list[np.ndarray]:
        """``L_j`` with ``xbar_j = L_j dx`` (see the module docstring)."""
        st = self.structure
        Pi_inv = []
        for j in range(st.M):
            E = st.E(j)
            Pi = E.T @ self.S[j] @ E if value_weighted else np.eye(E.shape[1])
            Pi_inv.append(np.linalg.inv(0.5 * (Pi + Pi.T)))
        G = sum(st.V[j] @ Pi_inv[j] @ st.V[j].T for j in range(st.M))
        G_inv = np.linalg.inv(G)
        return [st.E(j) @ Pi_inv[j] @ st.V[j].T @ G_inv for j in range(st.M)]

    def make_estimator(self, kind: str | None = None) -> 'Estimator':
        kind = kind or self.config.attribution
        if kind in self.split_maps:
            return SplitAttribution(self.split_maps[kind], kind)
        if kind == 'kalman':
            return KalmanAttribution(self)
        raise ValueError(f'attribution must be one of {ATTRIBUTIONS}, got {kind!r}')

    def local_values(self, xbar: Sequence[np.ndarray]) -> float:
        """``sum_j xbar_j' S_j xbar_j``, the sum of the nodes' (unconstrained) local values."""
        return float(sum(x @ self.S[j] @ x for j, x in enumerate(xbar)))

    def stage_cost(self, dx: np.ndarray, du: np.ndarray) -> float:
        """Plant-wide stage cost in outputs (see :func:`stage_cost`)."""
        return stage_cost(self.config, dx, du)


@functools.cache
def stage_weights(config: ControllerConfig) -> tuple[np.ndarray, np.ndarray]:
    """The plant-wide stage weights ``(Q, R)`` of the closed-loop cost: ``Q = sum_i rho_i C_i'
    Qy C_i`` on the 7 states, ``R = diag(rho_i r)`` on the 4 torques (read-only; computed once
    per configuration)."""
    Qy = np.diag(config.output_weights)
    Q = sum(config.rho[i] * output_matrix(i, tuple(config.outputs)).T @ Qy
            @ output_matrix(i, tuple(config.outputs)) for i in range(len(config.rho)))
    Q = 0.5 * (Q + Q.T)
    R = np.diag([config.rho[i] * config.input_weight for i in range(len(config.rho))])
    Q.flags.writeable = R.flags.writeable = False
    return Q, R


def stage_cost(config: ControllerConfig, dx: np.ndarray, du: np.ndarray) -> float:
    """``sum_i rho_i (y_i' Qy_i y_i + R_i du_i^2)`` with ``y_i = C_i dx``: the closed-loop
    cost every strategy is scored with (the same for all, computed from measurements)."""
    Q, R = stage_weights(config)
    dx, du = np.asarray(dx, float), np.asarray(du, float)
    return float(dx @ Q @ dx + du @ R @ du)


class Estimator:
    """Turns the measured deviation (and the applied deviation torques) into ``xbar_j``."""

    kind: str

    def update(self, dx: np.ndarray, du_applied: np.ndarray | None) -> list[np.ndarray]:
        raise NotImplementedError

    def reset(self) -> None:
        """Forget any state."""


class SplitAttribution(Estimator):
    """``xbar_j = L_j dx`` every sample (stateless)."""

    def __init__(self, maps: list[np.ndarray], kind: str):
        self.maps, self.kind = maps, kind

    def node(self, j: int, dx: np.ndarray) -> np.ndarray:
        return self.maps[j] @ dx

    def update(self, dx, du_applied=None):
        return [L @ dx for L in self.maps]


class KalmanAttribution(Estimator):
    """Steady-state Kalman filters, one per subsystem ``i`` (assumption A3)."""

    kind = 'kalman'

    def __init__(self, ctrl: VehicleController):
        st, p, r = ctrl.structure, ctrl.problem, ctrl.design.reform
        self.ctrl = ctrl
        self.A = [p.subsystem_A(i) for i in range(st.M)]
        self.B = [np.hstack([np.vstack([p.B[i][l] if l == j else np.zeros((p.A[i][l].shape[0],
                                                                              1))
                                        for l in range(st.M)]) for j in range(st.M)])
                  for i in range(st.M)]
        self.C = [np.hstack(st.blocks_C[i]) for i in range(st.M)]
        cfg = ctrl.config
        self.L = []
        for i in range(st.M):
            n, q = self.A[i].shape[0], self.C[i].shape[0]
            Pk = solve_discrete_are(self.A[i].T, self.C[i].T, cfg.kalman_process_noise * np.eye(n),
                                    cfg.kalman_measurement_noise * np.eye(q))
            self.L.append(Pk @ self.C[i].T @ np.linalg.inv(
                self.C[i] @ Pk @ self.C[i].T + cfg.kalman_measurement_noise * np.eye(q)))
        self._sub_offsets = np.cumsum(p.n_sub)[:-1]
        self.reform = r
        self.init = SplitAttribution(ctrl.split_maps['value_optimal'], 'value_optimal')
        self.x: list[np.ndarray] | None = None

    def reset(self) -> None:
        self.x = None

    def update(self, dx, du_applied=None):
        dx = np.asarray(dx, float)
        if self.x is None or du_applied is None:
            # first sample: start from the value-optimal split of the measurement
            xbar = self.init.update(dx)
            self.x = self._to_subsystems(xbar)
            return xbar
        for i in range(len(self.A)):
            pred = self.A[i] @ self.x[i] + self.B[i] @ np.asarray(du_applied, float)
            y = self.ctrl.structure.C[i] @ dx
            self.x[i] = pred + self.L[i] @ (y - self.C[i] @ pred)
        return self._to_virtual()

    def _to_subsystems(self, xbar: list[np.ndarray]) -> list[np.ndarray]:
        """``[x_1, .., x_M]`` from ``[xbar_1, .., xbar_M]`` (``x = T xbar``)."""
        x = self.reform.to_x(np.concatenate(xbar))
        return np.split(x, self._sub_offsets)

    def _to_virtual(self) -> list[np.ndarray]:
        """``[xbar_1, .., xbar_M]`` from the filters' ``[x_1, .., x_M]`` (``xbar = T' x``)."""
        return self.reform.split(self.reform.to_xbar(np.concatenate(self.x)))
