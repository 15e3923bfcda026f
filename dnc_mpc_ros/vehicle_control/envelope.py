"""The operating envelope: one certified D&C design per grid point ``(V, delta)`` (no rclpy).

A grid point's operating point is the car's own steady state at speed ``V`` and front
road-wheel angle ``delta`` with one torque on all four wheels
(:func:`vehicle_sim.driven_steady_state.equal_torque_steady_state`, the reference of the
manoeuvre metrics). Each point goes through the chain of the one-point design:

1. the steady state: none, or one beyond the tyres' limit, gives status
   ``'no_steady_state'`` with the reason;
2. its ZOH linear model (the simulator's linearization, Ts of the grid) and the plausibility
   checks of the nodes (:meth:`LinearModelData.check_plausible`);
3. the vehicle controller's structure and certified terminal design
   (:class:`~dnc_mpc_ros.vehicle_control.controller.VehicleController`: ``P_i``, ``K_i``, the
   terminal polytopes, the attribution, the fallback chain and its refusals), stored in the
   design store like the one-point design. A refusal gives status ``'refused'`` with the
   reason.

The grid (:class:`EnvelopeSpec`, ``config/envelope.yaml``) and the points' outcomes (with
their linear models) are stored as one JSON manifest next to the designs
(:func:`envelope_path`). :func:`load_envelope` refuses a manifest that does not match the
configuration it is loaded for (the controller parameters, the sample time, the grid, the
vehicle parameters when given: the error names the field) and re-certifies every certified
point's stored design; a point whose design does not re-certify, or whose design is missing,
refuses the whole envelope (no silent gaps). The design itself needs the vehicle model:
:mod:`dnc_mpc_ros.runner.envelope_design`.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from dnc_mpc_ros.core.design_cache import default_cache_dir
from dnc_mpc_ros.errors import ConfigError, DesignError, DncMpcError
from dnc_mpc_ros.paths import config_file
from dnc_mpc_ros.vehicle_control.controller import (ATTRIBUTIONS, ControllerConfig,
                                                    LinearModelData, VehicleController)

ENVELOPE_CONFIG_NAME = 'envelope.yaml'
#: the point statuses, in the order the table and the figure list them
CERTIFIED, REFUSED, NO_STEADY_STATE = 'certified', 'refused', 'no_steady_state'
STATUSES = (CERTIFIED, REFUSED, NO_STEADY_STATE)
#: the manifest's format (a stored manifest of another format is refused)
FORMAT = 2


def design_config(cfg: ControllerConfig, torque_margin: float) -> ControllerConfig:
    """``cfg`` with the torque limit less ``torque_margin``: what an envelope's points are
    designed with."""
    return dataclasses.replace(cfg, torque_limit=cfg.torque_limit - torque_margin)


@dataclass(frozen=True)
class EnvelopeSpec:
    """The grid and the scheduling distance (``config/envelope.yaml``).

    Attributes:
        speeds: grid speeds, m/s (increasing, positive).
        steering_deg: grid front road-wheel angles, deg (increasing).
        speed_scale: m/s, and steering_scale_deg: deg, the units of the scheduling distance
            (:class:`~dnc_mpc_ros.vehicle_control.schedule.Schedule`).
        torque_margin: N m: every point is designed for ``torque_limit - torque_margin``, so
            that a design regulating to a neighbour's steady state (a substitute) still
            plans within the limit.
        sample_time: Ts of the points' linear models, s.
        attribution: how the scheduled controllers attribute the measured deviation to the
            nodes (one of ``ATTRIBUTIONS``; the controller parameter ``attribution`` is the
            one-point design's). Default ``equal``: with ``value_optimal`` the D&C
            controllers without enough iterations let the car spin in the sine with dwell
            from 5.5 A (docs/envelope.md).
    """

    speeds: tuple[float, ...]
    steering_deg: tuple[float, ...]
    speed_scale: float = 5.0
    steering_scale_deg: float = 1.0
    torque_margin: float = 30.0
    sample_time: float = 0.1
    attribution: str = 'equal'

    def design_config(self, cfg: ControllerConfig) -> ControllerConfig:
        """The configuration every point is designed with (:func:`design_config`)."""
        return design_config(cfg, self.torque_margin)

    def validate(self, label: str = ENVELOPE_CONFIG_NAME) -> None:
        def bad(name: str, why: str):
            raise ConfigError(f'{label}: {name}', why)
        for name in ('speeds', 'steering_deg'):
            v = getattr(self, name)
            if len(v) < 1 or not all(isinstance(x, (int, float)) and math.isfinite(x)
                                     for x in v):
                bad(name, f'must be a non-empty list of finite numbers, got {list(v)!r}')
            if any(b <= a for a, b in zip(v, v[1:])):
                bad(name, f'must be strictly increasing, got {list(v)}')
        if self.speeds[0] <= 0:
            bad('speeds', f'must be positive, got {list(self.speeds)}')
        for name in ('speed_scale', 'steering_scale_deg', 'sample_time'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                bad(name, f'must be positive, got {v!r}')
        v = self.torque_margin
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            bad('torque_margin', f'must be >= 0 N m, got {v!r}')
        if self.attribution not in ATTRIBUTIONS:
            bad('attribution', f'must be one of {", ".join(ATTRIBUTIONS)}, got '
                               f'{self.attribution!r}')

    @property
    def grid(self) -> list[tuple[float, float]]:
        """Every ``(V, delta_rad)``, speed-major."""
        return [(float(V), math.radians(d)) for V in self.speeds for d in self.steering_deg]

    def to_dict(self) -> dict:
        return {'speeds': list(self.speeds), 'steering_deg': list(self.steering_deg),
                'speed_scale': self.speed_scale, 'steering_scale_deg': self.steering_scale_deg,
                'torque_margin': self.torque_margin, 'sample_time': self.sample_time,
                'attribution': self.attribution}


def load_envelope_spec(path: str | Path | None = None, sample_time: float = 0.1,
                       **overrides) -> EnvelopeSpec:
    """``config/envelope.yaml`` (or ``path``) as an :class:`EnvelopeSpec`; ConfigError naming
    the field for a bad one."""
    path = Path(path) if path is not None else config_file(ENVELOPE_CONFIG_NAME)
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path.name}: not valid YAML: {exc}') from exc
    if not isinstance(data, dict):
        raise ConfigError(f'{path.name}: expected a mapping with speeds and steering_deg')
    data = {**data, **overrides}
    known = {f.name for f in dataclasses.fields(EnvelopeSpec)} - {'sample_time'}
    unknown = set(data) - known
    if unknown:
        raise ConfigError(f'{path.name}: {sorted(unknown)[0]}',
                          f'unknown field (known: {", ".join(sorted(known))})')
    for name in ('speeds', 'steering_deg'):
        if name not in data:
            raise ConfigError(f'{path.name}: {name}', 'missing')
        if not isinstance(data[name], (list, tuple)):
            raise ConfigError(f'{path.name}: {name}', f'must be a list, got {data[name]!r}')
    spec = EnvelopeSpec(speeds=tuple(data['speeds']), steering_deg=tuple(data['steering_deg']),
                        speed_scale=data.get('speed_scale', 5.0),
                        steering_scale_deg=data.get('steering_scale_deg', 1.0),
                        torque_margin=data.get('torque_margin', 30.0),
                        sample_time=float(sample_time),
                        attribution=data.get('attribution', 'equal'))
    spec.validate(path.name)
    return spec


@dataclass(frozen=True)
class EnvelopePoint:
    """One grid point's outcome.

    Attributes:
        V: speed, m/s; delta: front road-wheel angle, rad.
        status: one of :data:`STATUSES`.
        reason: why the point is not certified ('' when it is).
        lm: its linear model (None without a steady state).
        method: the terminal design's route ('' unless certified).
        design_file: the stored design's file name in the design store ('' unless certified).
        seconds: wall time of the point's design, s.
    """

    V: float
    delta: float
    status: str
    reason: str = ''
    lm: LinearModelData | None = None
    method: str = ''
    design_file: str = ''
    seconds: float = 0.0

    @property
    def delta_deg(self) -> float:
        return math.degrees(self.delta)

    @property
    def certified(self) -> bool:
        return self.status == CERTIFIED

    def label(self) -> str:
        return f'V {self.V:g} m/s, delta {self.delta_deg:g} deg'

    def to_dict(self) -> dict:
        out = {'V': self.V, 'delta': self.delta, 'status': self.status, 'reason': self.reason,
               'method': self.method, 'design_file': self.design_file, 'seconds': self.seconds}
        if self.lm is not None:
            out['lm'] = {'A_d': self.lm.A_d.tolist(), 'B_d': self.lm.B_d.tolist(),
                         'x_ss': self.lm.x_ss.tolist(), 'u_ss': self.lm.u_ss.tolist(),
                         'Ts': self.lm.Ts}
        return out

    @classmethod
    def from_dict(cls, d: dict) -> 'EnvelopePoint':
        lm = d.get('lm')
        if lm is not None:
            lm = LinearModelData(A_d=np.asarray(lm['A_d'], float), B_d=np.asarray(lm['B_d'], float),
                                 x_ss=np.asarray(lm['x_ss'], float),
                                 u_ss=np.asarray(lm['u_ss'], float), Ts=float(lm['Ts']))
            lm.validate()
        status = d['status']
        if status not in STATUSES:
            raise ValueError(f'status must be one of {STATUSES}, got {status!r}')
        if status == CERTIFIED and lm is None:
            raise ValueError('a certified point without its linear model')
        return cls(V=float(d['V']), delta=float(d['delta']), status=status,
                   reason=str(d.get('reason', '')), lm=lm, method=str(d.get('method', '')),
                   design_file=str(d.get('design_file', '')),
                   seconds=float(d.get('seconds', 0.0)))


def fingerprint(value) -> str:
    """A SHA-256 (24 hex digits) of a JSON-able value, keys sorted, floats to 12 digits."""
    def norm(v):
        if isinstance(v, float):
            return float(f'{v:.12g}')
        if isinstance(v, dict):
            return {str(k): norm(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [norm(x) for x in v]
        return v
    text = json.dumps(norm(value), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def config_record(cfg: ControllerConfig) -> dict:
    """The controller parameters as stored in the manifest: every field but
    ``attribution``, which is the one-point design's (the scheduled controllers use
    :attr:`EnvelopeSpec.attribution`) and no part of a design."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in
            dataclasses.asdict(cfg).items() if k != 'attribution'}


def vehicle_record(params) -> dict:
    """The vehicle parameters as stored in the manifest (every field of the dataclass)."""
    return {k: (list(v) if isinstance(v, tuple) else v)
            for k, v in dataclasses.asdict(params).items()}


def envelope_path(spec: EnvelopeSpec, cfg: ControllerConfig, vehicle: dict,
                  cache_dir: Path | None = None) -> Path:
    """Where the manifest of this grid, controller configuration and vehicle is stored."""
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    key = fingerprint({'spec': spec.to_dict(), 'config': config_record(cfg),
                       'vehicle': vehicle, 'format': FORMAT})
    return cache_dir / f'envelope_{key}.json'


@dataclass
class Envelope:
    """A designed grid: the spec, every point's outcome, what it was designed for.

    ``controllers``: the certified points' controllers, by point index (filled by
    :func:`load_envelope`, and by the design)."""

    spec: EnvelopeSpec
    points: list[EnvelopePoint]
    config: dict
    vehicle: dict
    path: Path | None = None
    controllers: dict[int, VehicleController] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def certified(self) -> list[int]:
        return [i for i, p in enumerate(self.points) if p.certified]

    def counts(self) -> dict[str, int]:
        return {s: sum(p.status == s for p in self.points) for s in STATUSES}

    def to_dict(self) -> dict:
        return {'format': FORMAT, 'spec': self.spec.to_dict(), 'config': self.config,
                'vehicle': self.vehicle, 'seconds': self.seconds,
                'points': [p.to_dict() for p in self.points]}


def store_envelope(env: Envelope, path: Path) -> None:
    """Write the manifest atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix='.tmp')
    try:
        with os.fdopen(fd, 'w') as fh:
            json.dump(env.to_dict(), fh)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


# ---------------------------------------------------------------------- load
class EnvelopeError(DesignError):
    """A stored envelope that cannot be used (names the file and the field or point)."""


def _first_difference(stored: dict, current: dict) -> str | None:
    for key in sorted(set(stored) | set(current)):
        a, b = stored.get(key), current.get(key)
        if fingerprint(a) != fingerprint(b):
            return f'{key} (stored {a!r}, now {b!r})'
    return None


def load_envelope(path: str | Path, cfg: ControllerConfig, sample_time: float,
                  vehicle: dict | None = None, spec: EnvelopeSpec | None = None,
                  cache_dir: Path | None = None) -> Envelope:
    """The stored envelope at ``path``, checked against what it is loaded for (``cfg``, the
    sample time, and when given the vehicle parameters and the grid) and every certified
    point re-certified from the design store.

    Raises:
        EnvelopeError: naming the file and the first field that differs, the point whose
            stored design is missing or fails its re-certification, or a malformed manifest.
    """
    path = Path(path)
    where = f'envelope {path}'
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise EnvelopeError(f'{where}: no such file (make it with dnc-mpc design '
                            '--envelope)') from exc
    except (OSError, ValueError) as exc:
        raise EnvelopeError(f'{where}: unreadable ({exc})') from exc
    try:
        if data.get('format') != FORMAT:
            raise EnvelopeError(f'{where}: format {data.get("format")!r}, expected {FORMAT}')
        stored_spec = EnvelopeSpec(speeds=tuple(data['spec']['speeds']),
                                   steering_deg=tuple(data['spec']['steering_deg']),
                                   speed_scale=float(data['spec']['speed_scale']),
                                   steering_scale_deg=float(data['spec']['steering_scale_deg']),
                                   torque_margin=float(data['spec']['torque_margin']),
                                   sample_time=float(data['spec']['sample_time']),
                                   attribution=str(data['spec']['attribution']))
        stored_spec.validate(where)
        points = [EnvelopePoint.from_dict(p) for p in data['points']]
        config, stored_vehicle = dict(data['config']), dict(data['vehicle'])
    except EnvelopeError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise EnvelopeError(f'{where}: malformed manifest ({type(exc).__name__}: {exc})') \
            from exc
    if not math.isclose(stored_spec.sample_time, sample_time, rel_tol=1e-9):
        raise EnvelopeError(f'{where}: designed for Ts = {stored_spec.sample_time:g} s, loaded '
                            f'for Ts = {sample_time:g} s')
    diff = _first_difference(config, config_record(cfg))
    if diff:
        raise EnvelopeError(f'{where}: designed for other controller parameters: {diff}')
    if vehicle is not None:
        diff = _first_difference(stored_vehicle, vehicle)
        if diff:
            raise EnvelopeError(f'{where}: designed for another vehicle: {diff}')
    if spec is not None:
        diff = _first_difference(stored_spec.to_dict(), spec.to_dict())
        if diff:
            raise EnvelopeError(f'{where}: another grid: {diff}')
    if [(p.V, p.delta) for p in points] != stored_spec.grid:
        raise EnvelopeError(f'{where}: its points are not the grid of its spec')
    env = Envelope(spec=stored_spec, points=points, config=config, vehicle=stored_vehicle,
                   path=path, seconds=float(data.get('seconds', 0.0)))
    cache_dir = Path(cache_dir) if cache_dir is not None else path.parent
    for i in env.certified:
        p = points[i]
        if not math.isclose(p.lm.Ts, sample_time, rel_tol=1e-9):
            raise EnvelopeError(f'{where}: point {p.label()}: Ts {p.lm.Ts:g} s')
        try:
            ctrl = VehicleController(p.lm, stored_spec.design_config(cfg), cache_dir=cache_dir,
                                     stored_only=True)
        except (DncMpcError, ValueError) as exc:
            raise EnvelopeError(f'{where}: point {p.label()}: {exc}') from exc
        if ctrl.design_path.name != p.design_file:
            raise EnvelopeError(f'{where}: point {p.label()}: its design is '
                                f'{ctrl.design_path.name}, the manifest names {p.design_file}')
        env.controllers[i] = ctrl
    return env


def points_table(env: Envelope) -> list[dict]:
    """One row per point: V, delta (deg), status, route or reason."""
    return [{'V': p.V, 'delta_deg': round(p.delta_deg, 9), 'status': p.status,
             'detail': p.method if p.certified else p.reason, 'seconds': p.seconds}
            for p in env.points]
