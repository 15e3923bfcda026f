"""The two-track vehicle model, its steady state, linearization and plant (paper Section 6.2)."""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from vehicle_sim.linearize import LinearModel, linearize, zoh_discretize
from vehicle_sim.model import TwoTrackModel
from vehicle_sim.parameters import (
    FIELD_SPECS,
    VehicleConfigError,
    load_vehicle_parameters,
)
from vehicle_sim.plant import Plant, PlantError
from vehicle_sim.steady_state import (
    PAPER_BETA,
    PAPER_V,
    PAPER_YAW_RATE,
    SteadyStateError,
    solve_steady_state,
)

TORQUE_LIMIT = 400.0  # N m, paper Section 6.2
TS = 0.1  # s, paper Section 6.2


@pytest.fixture(scope='module')
def model() -> TwoTrackModel:
    return TwoTrackModel()


@pytest.fixture(scope='module')
def ss(model):
    return solve_steady_state(model)


@pytest.fixture(scope='module')
def lm(model, ss) -> LinearModel:
    return linearize(model, ss, Ts=TS)


@pytest.fixture(scope='module')
def plant(model) -> Plant:
    return Plant(model, Ts=TS)


@pytest.fixture(scope='module')
def tight_plant(model) -> Plant:
    """Tolerances far below the O(eps^2) linearization errors the slope test measures."""
    return Plant(model, Ts=TS, abstol=1e-14, reltol=1e-12)


def _yaml_without(tmp_path: Path, field: str) -> Path:
    from dnc_mpc_ros.paths import config_file
    data = yaml.safe_load(config_file('vehicle.yaml').read_text())
    del data[field]
    path = tmp_path / 'vehicle.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


# ---------------------------------------------------------------------------- parameters
def test_default_parameters_are_the_design_set():
    p = load_vehicle_parameters()
    assert (p.mass, p.yaw_inertia, p.l_f, p.l_r) == (1250.0, 1800.0, 1.2, 1.2)
    assert (p.track_width, p.wheel_radius, p.wheel_inertia) == (1.5, 0.3, 1.0)
    assert (p.tire_B, p.tire_C, p.tire_D, p.gravity) == (10.0, 1.9, 1.0, 9.81)
    assert p.steering_angle == pytest.approx(math.radians(10.0))
    assert p.torque_limit == TORQUE_LIMIT
    assert not p.load_transfer and p.drag_area == 0.0 and p.rolling_resistance == 0.0
    assert sum(p.static_normal_loads) == pytest.approx(p.mass * p.gravity)


def test_every_yaml_entry_has_value_unit_and_source():
    from dnc_mpc_ros.paths import config_file
    data = yaml.safe_load(config_file('vehicle.yaml').read_text())
    assert set(data) == set(FIELD_SPECS)
    for name, entry in data.items():
        assert set(entry) == {'value', 'unit', 'source'}, name
        assert entry['unit'] == FIELD_SPECS[name].unit and entry['source'].strip(), name


def test_error_message_names_the_field():
    with pytest.raises(VehicleConfigError) as err:
        load_vehicle_parameters(overrides={'mass': -3})
    assert str(err.value) == "vehicle.yaml: field 'mass' must be positive, got -3"


@pytest.mark.parametrize('overrides, field, words', [
    ({'mass': -1250.0}, 'mass', 'positive'),
    ({'yaw_inertia': float('nan')}, 'yaw_inertia', 'finite'),
    ({'wheel_radius': 0.0}, 'wheel_radius', 'positive'),
    ({'wheel_inertia': float('inf')}, 'wheel_inertia', 'finite'),
    ({'l_f': '1.2'}, 'l_f', 'number'),
    ({'tire_D': 0.0}, 'tire_D', 'positive'),
    ({'tire_C': 2.5}, 'tire_C', '(0, 2]'),
    ({'steering_angle_deg': 95.0}, 'steering_angle_deg', 'deg'),
    ({'drag_area': -0.1}, 'drag_area', 'non-negative'),
    ({'load_transfer': 1}, 'load_transfer', 'true or false'),
    ({'load_transfer': True, 'cog_height': 0.0}, 'cog_height', 'positive'),
    ({'massa': 1.0}, 'massa', 'unknown'),
])
def test_bad_values_are_refused_naming_the_field(overrides, field, words):
    with pytest.raises(VehicleConfigError, match=f"field '{field}'") as err:
        load_vehicle_parameters(overrides=overrides)
    assert words in str(err.value)


def test_missing_field_is_named(tmp_path):
    with pytest.raises(VehicleConfigError, match="field 'wheel_radius' is missing"):
        load_vehicle_parameters(_yaml_without(tmp_path, 'wheel_radius'))


def test_nan_and_wrong_unit_in_the_file_are_named(tmp_path):
    from dnc_mpc_ros.paths import config_file
    data = yaml.safe_load(config_file('vehicle.yaml').read_text())
    data['mass']['value'] = float('nan')
    path = tmp_path / 'car.yaml'
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(VehicleConfigError, match=r"car\.yaml: field 'mass' must be a finite"):
        load_vehicle_parameters(path)
    data['mass'] = {'value': 2750.0, 'unit': 'lb', 'source': 'brochure'}
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(VehicleConfigError, match="field 'mass' must be given in unit 'kg'"):
        load_vehicle_parameters(path)


# ---------------------------------------------------------------------------- steady state
def test_steady_state_at_the_papers_point(model, ss):
    assert ss.residual_norm <= 1e-9
    assert np.linalg.norm(model.f_numeric(ss.x_ss, ss.u_ss, ss.p_ss)) <= 1e-9
    np.testing.assert_allclose(ss.x_ss[:3], [PAPER_V, PAPER_BETA, PAPER_YAW_RATE])
    assert ss.delta == pytest.approx(math.radians(10.0)) and ss.mu_scale == 1.0
    assert np.all(np.abs(ss.u_ss) <= TORQUE_LIMIT)
    assert np.all(ss.x_ss[3:] > 0.0)
    with pytest.raises(ValueError):
        ss.x_ss[0] = 0.0  # read-only: the dataclass is frozen and so are its arrays


def test_steady_state_is_the_minimum_norm_torque_distribution(model, ss):
    """KKT of min |T|^2 s.t. f = 0: the gradient (0, 2T) lies in the row space of df/d(w, T)."""
    A, B = model.jacobians_numeric(ss.x_ss, ss.u_ss, ss.p_ss)
    J = np.hstack([A[:, 3:], B])  # 7 x 8: derivatives w.r.t. the unknowns (w, T)
    grad = np.r_[np.zeros(4), 2.0 * ss.u_ss]
    lam, *_ = np.linalg.lstsq(J.T, grad, rcond=None)
    assert np.linalg.norm(J.T @ lam - grad) <= 1e-6 * np.linalg.norm(grad)
    # and any other equilibrium nearby (along the null space of J) has a larger torque norm
    null = np.linalg.svd(J)[2][-1]
    assert abs(null[4:] @ ss.u_ss) <= 1e-6 * np.linalg.norm(ss.u_ss)


def test_straight_line_equilibrium_has_zero_torque_and_free_rolling_wheels(model):
    ss = solve_steady_state(model, V=20.0, beta=0.0, yaw_rate=0.0, delta=0.0)
    np.testing.assert_allclose(ss.u_ss, 0.0, atol=1e-8)
    np.testing.assert_allclose(ss.x_ss[3:], 20.0 / model.params.wheel_radius, rtol=1e-12)


def test_straight_line_with_resistance_needs_equal_driving_torques():
    pr = load_vehicle_parameters(overrides={'drag_area': 0.6, 'rolling_resistance': 0.012})
    m = TwoTrackModel(pr)
    V = 20.0  # m/s
    ss = solve_steady_state(m, V=V, beta=0.0, yaw_rate=0.0, delta=0.0)
    resistance = (0.5 * pr.air_density * pr.drag_area * V ** 2
                  + pr.rolling_resistance * pr.mass * pr.gravity * math.tanh(V / pr.slip_speed_eps))
    np.testing.assert_allclose(ss.u_ss, resistance * pr.wheel_radius / 4.0, rtol=1e-8)
    assert np.all(ss.x_ss[3:] > V / pr.wheel_radius)  # driving wheels turn faster: s_x < 0


def test_torque_outside_the_limit_fails_loudly(model, ss):
    limit = 0.9 * float(np.max(np.abs(ss.u_ss)))
    with pytest.raises(SteadyStateError, match=r'T_\w+ = .* N m lies outside'):
        solve_steady_state(model, torque_limit=limit)


def test_a_point_that_is_no_equilibrium_fails_loudly(model):
    with pytest.raises(SteadyStateError, match='IPOPT failed'):
        solve_steady_state(model, V=15.0, beta=0.01, yaw_rate=0.3, delta=0.05)
    with pytest.raises(SteadyStateError, match='V must be positive'):
        solve_steady_state(model, V=0.0)


def test_the_steady_states_refusals_say_why_and_slow_points_are_no_refusal(model):
    """Each refusal of solve_steady_state names its cause (a non-finite point, a wheel that
    would roll backwards with its free-rolling speeds, IPOPT's infeasibility with the hint to
    choose a consistent point); straight running at 0.2 and 0.5 m/s (wheel speeds below 1
    rad/s) is an equilibrium, not a refusal."""
    with pytest.raises(SteadyStateError, match=r'non-finite operating point \[nan, '):
        solve_steady_state(model, V=float('nan'))
    with pytest.raises(SteadyStateError, match=r'a wheel would roll backwards at V=1 m/s.*'
                                               r'free-rolling speeds \[-4\.167, 10\.833'):
        solve_steady_state(model, V=1.0, beta=0.0, yaw_rate=3.0, delta=0.0)
    with pytest.raises(SteadyStateError, match=r'Infeasible_Problem_Detected.*no wheel speeds '
                                               r'make this point an equilibrium .*choose a '
                                               r'consistent \(V, beta, yaw_rate, delta\)'):
        solve_steady_state(model, V=15.0, beta=0.01, yaw_rate=0.3, delta=0.05)
    pr = model.params
    for V in (0.2, 0.5):   # free rolling: w = V / R on every wheel, zero torque
        ss = solve_steady_state(model, V=V, beta=0.0, yaw_rate=0.0, delta=0.0)
        np.testing.assert_allclose(ss.x_ss[3:], V / pr.wheel_radius, rtol=1e-9)
        np.testing.assert_allclose(ss.u_ss, 0.0, atol=1e-9)


def test_a_wheel_with_zero_free_rolling_speed_is_refused(model):
    """The guard's boundary: in a left turn with beta = delta = 0 the left wheels' contact
    points move at ``V - r w/2`` (track width w), so ``V = w/2`` with ``r = 1 rad/s`` stops
    them exactly (free-rolling speed 0, not positive): refused by the guard, which names the
    free-rolling speeds ``(V -+ r w/2) / R``, before IPOPT is asked."""
    pr = model.params
    V, r = 0.5 * pr.track_width, 1.0
    w0 = np.array([V - r * pr.track_width / 2, V + r * pr.track_width / 2] * 2) / pr.wheel_radius
    np.testing.assert_array_equal(w0, [0.0, 5.0, 0.0, 5.0])
    np.testing.assert_array_equal(model.free_rolling_wheel_speeds(V, 0.0, r, 0.0), w0)
    with pytest.raises(SteadyStateError, match=r'^a wheel would roll backwards at V=0\.75 m/s, '
                                               r'.*: free-rolling speeds \[0\.0, 5\.0, 0\.0, '
                                               r'5\.0\] rad/s$'):
        solve_steady_state(model, V=V, beta=0.0, yaw_rate=r, delta=0.0)


def test_free_rolling_at_a_crawl_and_no_locked_wheel_equilibrium(model):
    """The NLP bounds each wheel speed below by 0.2 times its free-rolling speed (the
    steady state is one of rolling wheels). The straight free-rolling equilibrium (``w = V /
    R``, zero torque: no slip, no force) lies inside that bound at any ``V > 0``, also at a
    crawl of 0.05 and 0.1 m/s (0.17 and 0.33 rad/s). A degenerate equilibrium below it is no
    answer: straight ahead at 11 m/s with the front wheels steered by 0.05 rad, the forces
    balance with the front wheels locked (w = 0, sliding: their force lies along the car's
    velocity, against the driven rear wheels), which the bound excludes, and the point is
    refused as infeasible."""
    pr = model.params
    for V in (0.05, 0.1):
        ss = solve_steady_state(model, V=V, beta=0.0, yaw_rate=0.0, delta=0.0)
        np.testing.assert_allclose(ss.x_ss[3:], V / pr.wheel_radius, rtol=1e-9)
        np.testing.assert_allclose(ss.u_ss, 0.0, atol=1e-9)
    with pytest.raises(SteadyStateError, match=r'Infeasible_Problem_Detected.*no wheel speeds '
                                               r'make this point an equilibrium'):
        solve_steady_state(model, V=11.0, beta=0.0, yaw_rate=0.0, delta=0.05)


def test_ipopts_failure_names_its_status_and_only_infeasibility_gets_the_hint(model):
    """A failed solve names IPOPT's return status and the point; the hint to choose a
    consistent point follows the point only for ``Infeasible_Problem_Detected`` (the tyres
    cannot supply the forces), not for another failure: a straight run at 1e20 m/s, whose
    iterates diverge."""
    with pytest.raises(SteadyStateError) as err:
        solve_steady_state(model, V=15.0, beta=0.01, yaw_rate=0.3, delta=0.05)
    assert re.fullmatch(r'IPOPT failed \(Infeasible_Problem_Detected\) for the steady state at '
                        r'V=15 m/s, beta=0\.572958 deg, yaw_rate=17\.1887 deg/s, delta=2\.86479 '
                        r'deg: no wheel speeds make this point an equilibrium \(the tyres cannot '
                        r'supply the forces it needs\); choose a consistent \(V, beta, yaw_rate, '
                        r'delta\)', str(err.value)), str(err.value)
    with pytest.raises(SteadyStateError) as err:
        solve_steady_state(model, V=1e20, beta=0.0, yaw_rate=0.0, delta=0.0)
    found = re.fullmatch(r'IPOPT failed \((\w+)\) for the steady state at V=1e\+20 m/s, '
                         r'beta=0 deg, yaw_rate=0 deg/s, delta=0 deg', str(err.value))
    assert found and found[1] != 'Infeasible_Problem_Detected', str(err.value)


def test_the_steady_state_reports_ipopts_status_and_prints_nothing(capfd):
    """``solver_status`` is IPOPT's return status (``Solve_Succeeded`` for a solve that met
    its tolerances); building the NLP, solving a point and refusing one write nothing to
    stdout or stderr (no IPOPT banner, iteration log or CasADi timing table: the nodes log
    through ROS)."""
    model = TwoTrackModel()
    capfd.readouterr()
    ss = solve_steady_state(model)
    with pytest.raises(SteadyStateError):
        solve_steady_state(model, V=15.0, beta=0.01, yaw_rate=0.3, delta=0.05)
    out, err = capfd.readouterr()
    assert (out, err) == ('', '')
    assert ss.solver_status == 'Solve_Succeeded'


def test_the_steady_state_nlp_is_built_once_per_model(monkeypatch):
    """The module's promise: the solver is built once per model and reused for every point
    (the point is an NLP parameter). Counted at ``casadi.nlpsol``: two points of one model
    build one solver, a second model its own."""
    import casadi

    built = []
    nlpsol = casadi.nlpsol

    def counting(*args, **kwargs):
        built.append(args[0])
        return nlpsol(*args, **kwargs)

    monkeypatch.setattr(casadi, 'nlpsol', counting)
    model = TwoTrackModel()
    a = solve_steady_state(model)
    b = solve_steady_state(model, V=20.0, beta=0.0, yaw_rate=0.0, delta=0.0)
    assert len(built) == 1
    assert not np.array_equal(a.x_ss, b.x_ss)
    solve_steady_state(TwoTrackModel())
    assert len(built) == 2


# ---------------------------------------------------------------------------- model
def test_positive_torque_drives(model, plant):
    """Sign convention: a positive torque spins the wheel up and then accelerates the car."""
    V = 10.0  # m/s
    x = np.r_[V, 0.0, 0.0, model.free_rolling_wheel_speeds(V, 0.0, 0.0, 0.0)]
    p = model.nominal_parameters(delta=0.0)
    u = np.full(4, 100.0)  # N m
    xdot = model.f_numeric(x, u, p)
    np.testing.assert_allclose(xdot[:3], 0.0, atol=1e-9)
    np.testing.assert_allclose(xdot[3:], 100.0 / model.params.wheel_inertia)
    x1 = plant.step(x, u, p)
    assert x1[0] > V and np.all(x1[3] > x[3])
    pr = model.params
    effective_mass = pr.mass + 4 * pr.wheel_inertia / pr.wheel_radius ** 2  # kg
    expected_dV = 4 * 100.0 / pr.wheel_radius / effective_mass * TS  # m/s, after the slip builds
    assert x1[0] - V == pytest.approx(expected_dV, rel=0.03)


def test_left_steer_turns_left(model, plant):
    V = 10.0
    x = np.r_[V, 0.0, 0.0, model.free_rolling_wheel_speeds(V, 0.0, 0.0, 0.0)]
    x1 = plant.step(x, np.zeros(4), model.nominal_parameters(delta=math.radians(5.0)))
    assert x1[2] > 0.0  # counter-clockwise yaw rate


def test_jacobians_match_finite_differences(model, ss):
    rng = np.random.default_rng(1)
    for x, u in [(np.array(ss.x_ss), np.array(ss.u_ss)),
                 (ss.x_ss + rng.normal(0, [0.5, 0.02, 0.05, 1, 1, 1, 1]), ss.u_ss + 20.0)]:
        A, B = model.jacobians_numeric(x, u, ss.p_ss)
        h_x = 1e-6 * np.maximum(1.0, np.abs(x))
        fd_A = np.column_stack([
            (model.f_numeric(x + h * e, u, ss.p_ss) - model.f_numeric(x - h * e, u, ss.p_ss))
            / (2 * h) for h, e in zip(h_x, np.eye(7), strict=True)])
        fd_B = np.column_stack([
            (model.f_numeric(x, u + e, ss.p_ss) - model.f_numeric(x, u - e, ss.p_ss)) / 2.0
            for e in np.eye(4)])
        np.testing.assert_allclose(A, fd_A, rtol=1e-6, atol=1e-6 * np.abs(A).max())
        np.testing.assert_allclose(B, fd_B, rtol=1e-9, atol=1e-12)


def test_model_is_finite_at_its_singular_points(model):
    """Regularized slips: standstill, locked or reversing wheels, exactly zero slip."""
    p = model.nominal_parameters()
    for x in ([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
              [10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
              [1.0, 0.1, 0.2, -5.0, 3.0, 0.0, -0.01],
              [10.0, 0.0, 0.0, 33.3, 33.3, 33.3, 33.3]):
        for g in (model.f_numeric(x, np.zeros(4), p), *model.jacobians_numeric(x, np.ones(4), p)):
            assert np.all(np.isfinite(g)), x


def test_coasting_from_the_cornering_point_stays_finite(model, plant, ss):
    X = plant.simulate(ss.x_ss, np.zeros((80, 4)), ss.p_ss)  # 8 s, zero torque
    assert np.all(np.isfinite(X))
    assert np.all(np.diff(X[:, 0]) < 0.0) and X[-1, 0] < 0.8 * PAPER_V


def test_braking_and_coasting_down_to_low_speed_stays_finite():
    """Brake at -60 N m for 3 s, then coast 7 s: with rolling resistance the car nearly stops."""
    m = TwoTrackModel(load_vehicle_parameters(overrides={'rolling_resistance': 0.012}))
    pl = Plant(m, Ts=TS)
    V0 = 3.0  # m/s
    x0 = np.r_[V0, 0.0, 0.0, m.free_rolling_wheel_speeds(V0, 0.0, 0.0)]
    U = np.vstack([np.full((30, 4), -60.0), np.zeros((70, 4))])
    X = pl.simulate(x0, U, m.nominal_parameters())
    assert np.all(np.isfinite(X))
    assert X[-1, 0] < 0.1 and np.all(np.abs(X[-1, 3:]) < 1.0)


def test_load_transfer_moves_load_to_the_outer_wheels():
    pr = load_vehicle_parameters(overrides={'load_transfer': True})
    m = TwoTrackModel(pr)
    ss = solve_steady_state(m)
    assert ss.residual_norm <= 1e-9
    Fz = np.asarray(m.tyres(ss.x_ss, ss.u_ss, ss.p_ss)[4]).ravel()
    assert Fz.sum() == pytest.approx(pr.mass * pr.gravity)
    assert Fz[1] > Fz[0] and Fz[3] > Fz[2]  # left turn: right wheels are the outer ones


# ---------------------------------------------------------------------------- linearization
def test_linearization_error_is_second_order(tight_plant, ss, lm):
    """One-sample prediction error of the ZOH model vs the nonlinear plant shrinks as eps^2."""
    dx = np.r_[1.0, math.radians(1.0), math.radians(5.0), 1.0, 1.0, -1.0, 1.0]
    du = np.r_[10.0, -10.0, 10.0, 5.0]
    epsilons = np.array([1e-2, 1e-3, 1e-4])
    errors = []
    for eps in epsilons:
        x_next = tight_plant.step(ss.x_ss + eps * dx, ss.u_ss + eps * du, ss.p_ss)
        predicted = ss.x_ss + lm.A_d @ (eps * dx) + lm.B_d @ (eps * du)
        errors.append(np.linalg.norm(x_next - predicted))
    slope = np.polyfit(np.log10(epsilons), np.log10(errors), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.15), (slope, errors)


def test_discrete_eigenvalues_are_exp_of_the_continuous_ones(lm):
    np.testing.assert_allclose(lm.eig_d, np.exp(lm.eig_c * TS), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(lm.A_c)),
                               np.sort_complex(lm.eig_c), rtol=1e-10)


def test_zoh_matrices(lm):
    assert lm.A_c.shape == (7, 7) and lm.B_c.shape == (7, 4)
    assert lm.A_d.shape == (7, 7) and lm.B_d.shape == (7, 4) and lm.Ts == TS
    # B_c is [0; I / I_w]: the torques act on the wheels only
    np.testing.assert_allclose(lm.B_c, np.vstack([np.zeros((3, 4)), np.eye(4)]))
    # the ZOH of a scalar integrator is (1, Ts)
    A1, B1 = zoh_discretize(np.zeros((1, 1)), np.ones((1, 1)), TS)
    np.testing.assert_allclose([A1[0, 0], B1[0, 0]], [1.0, TS])
    # exact for constant inputs: the half-sample composition equals the full sample
    Ah, Bh = zoh_discretize(lm.A_c, lm.B_c, TS / 2)
    np.testing.assert_allclose(Ah @ Ah, lm.A_d, atol=1e-12)
    np.testing.assert_allclose(Ah @ Bh + Bh, lm.B_d, atol=1e-12)


def test_linear_model_round_trips_through_json(lm):
    back = LinearModel.from_dict(json.loads(json.dumps(lm.to_dict())))
    for name in ('A_c', 'B_c', 'A_d', 'B_d', 'x_ss', 'u_ss', 'eig_c', 'eig_d', 'p_ss'):
        np.testing.assert_array_equal(getattr(back, name), getattr(lm, name))
    assert back.Ts == lm.Ts and back.state_names == lm.state_names
    assert back.input_names == lm.input_names
    assert back.eig_c.dtype == complex and back.eig_d.dtype == complex
    # a file written before p_ss was recorded still loads, with an empty p_ss
    old = lm.to_dict()
    del old['p_ss']
    assert LinearModel.from_dict(old).p_ss.shape == (0,)


# ---------------------------------------------------------------------------- plant
def test_plant_holds_the_steady_state(plant, ss):
    np.testing.assert_allclose(plant.step(ss.x_ss, ss.u_ss, ss.p_ss), ss.x_ss, atol=1e-8)


def test_plant_refuses_bad_inputs(model, plant, ss):
    with pytest.raises(PlantError, match='u must be finite'):
        plant.step(ss.x_ss, [0.0, np.nan, 0.0, 0.0], ss.p_ss)
    with pytest.raises(PlantError, match='x must be finite'):
        plant.step(np.r_[np.inf, ss.x_ss[1:]], ss.u_ss, ss.p_ss)
    with pytest.raises(PlantError, match='p must have 3 entries'):
        plant.step(ss.x_ss, ss.u_ss, [0.1, 1.0])
    with pytest.raises(ValueError, match='method'):
        Plant(model, method='rk')


def test_idas_and_cvodes_agree(model, plant, ss):
    x0 = ss.x_ss + np.r_[-1.0, 0.03, -0.08, np.zeros(4)]
    x_idas = Plant(model, Ts=TS, method='idas').step(x0, ss.u_ss, ss.p_ss)
    np.testing.assert_allclose(x_idas, plant.step(x0, ss.u_ss, ss.p_ss), rtol=1e-6, atol=1e-7)


def test_linearization_check_tells_a_right_model_from_a_wrong_one(model, ss, lm):
    """The one-sample error of the ZOH model is O(eps^2) (slope 2) for the true Jacobians and
    O(eps) (slope 1) for a wrong one: the check must tell them apart."""
    import dataclasses

    from vehicle_sim.linearize import linearization_check
    good = linearization_check(model, ss, lm)
    assert good['epsilons'] == [1e-2, 1e-3, 1e-4] and len(good['errors']) == 3
    assert 1.8 <= good['slope'] <= 2.2
    assert good['errors'][0] > good['errors'][1] > good['errors'][2] > 0
    # each error is the documented one-sample prediction error, recomputed here
    plant = Plant(model, lm.Ts, abstol=1e-14, reltol=1e-12)
    dx = np.array([1.0, math.radians(1.0), math.radians(5.0), 1.0, 1.0, -1.0, 1.0])
    du = np.array([10.0, -10.0, 10.0, 5.0])
    for e, err in zip(good['epsilons'], good['errors']):
        x1 = plant.step(ss.x_ss + e * dx, ss.u_ss + e * du, ss.p_ss)
        pred = ss.x_ss + lm.A_d @ (e * dx) + lm.B_d @ (e * du)
        assert err == pytest.approx(np.linalg.norm(x1 - pred), rel=1e-6)
    slope = np.polyfit(np.log10(good['epsilons']), np.log10(good['errors']), 1)[0]
    assert good['slope'] == pytest.approx(slope, rel=1e-12)
    wrong = dataclasses.replace(lm, B_d=1.05 * np.asarray(lm.B_d))
    bad = linearization_check(model, ss, wrong)
    assert 0.8 <= bad['slope'] <= 1.2 and bad['errors'][2] > 10 * good['errors'][2]
    # at another sample time the check integrates over that sample time (the model's own)
    from vehicle_sim.linearize import linearize
    half = linearization_check(model, ss, linearize(model, ss, lm.Ts / 2))
    assert 1.8 <= half['slope'] <= 2.2 and half['errors'][0] < good['errors'][0]
