"""The condensed, warm-started MPC against a direct cvxpy formulation of e:MPC."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg as sla

from controller.governor import Reference
from controller.tracking_mpc import TrackingMPC
from tests.conftest import random_stabilisable


def cvxpy_mpc(A, B, Q, R, Qf, N, x0, ua, u_max, u_prime, xr, ur):
    """``e:MPC`` written out with states as variables (no condensing)."""
    d, m = B.shape
    x = cp.Variable((N + 1, d))
    u = cp.Variable((N, m))
    cost = cp.quad_form(x[N] - xr[N], Qf)
    for i in range(N):
        cost += cp.quad_form(x[i] - xr[i], Q) + cp.quad_form(u[i] - ur[i], R)
    cons = [x[0] == x0, cp.abs(u[0] + ua) <= u_max]
    cons += [x[i + 1] == A @ x[i] + B @ u[i] for i in range(N)]
    if N > 1:
        cons += [cp.abs(u[1:]) <= np.tile(u_prime, (N - 1, 1))]
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert prob.status == cp.OPTIMAL
    return u.value, prob.value


@pytest.mark.parametrize("d,m,solver", [(2, 1, "daqp"), (3, 2, "daqp"), (2, 1, "osqp"), (4, 2, "osqp")])
def test_condensed_mpc_equals_cvxpy(d, m, solver):
    rng = np.random.default_rng(d * 10 + m)
    A, B = random_stabilisable(rng, d, m)
    Q = np.diag(rng.uniform(0.5, 2.0, d))
    R = np.diag(rng.uniform(0.5, 2.0, m))
    Qf = sla.solve_discrete_are(A, B, Q, R)
    N, Ng = 8, 12
    u_max = rng.uniform(0.5, 1.0, m)
    u_prime = u_max * 0.6
    ref = Reference(x=np.vstack([rng.standard_normal((Ng, d)) * 0.3, np.zeros((1, d))]),
                    u=rng.uniform(-1, 1, (Ng, m)) * u_prime, cost=0.0)
    mpc = TrackingMPC(A, B, Q, R, Qf, N, u_max, u_prime, ref, solver=solver, fallback=None)
    for trial in range(12):
        t = int(rng.integers(0, Ng + 5))
        x = rng.standard_normal(d) * rng.choice([0.1, 1.0, 5.0])  # includes heavy saturation
        ua = rng.uniform(-1, 1, m) * (u_max - u_prime)
        sol = mpc.solve(t, x, ua)
        xr = ref.states(t, N + 1)
        ur = ref.inputs(t, N)
        u_ref, v_ref = cvxpy_mpc(A, B, Q, R, Qf, N, x, ua, u_max, u_prime, xr, ur)
        assert np.max(np.abs(sol.u - u_ref)) < 1e-6
        assert abs(sol.value - v_ref) <= 1e-6 * max(1.0, abs(v_ref))
        # V_m of the returned inputs, evaluated independently by simulation.
        xs = [x]
        for i in range(N):
            xs.append(A @ xs[-1] + B @ sol.u[i])
        v_sim = sum((xs[i] - xr[i]) @ Q @ (xs[i] - xr[i]) + (sol.u[i] - ur[i]) @ R @ (sol.u[i] - ur[i]) for i in range(N))
        v_sim += (xs[N] - xr[N]) @ Qf @ (xs[N] - xr[N])
        assert abs(sol.value - v_sim) <= 1e-9 * max(1.0, v_sim)
        assert np.allclose(sol.predicted, np.array(xs), atol=1e-10)


def test_value_gradient_matches_finite_differences():
    """The envelope-theorem gradient against central differences of V_m(x)."""
    rng = np.random.default_rng(3)
    A, B = random_stabilisable(rng, 3, 2)
    Q, R = np.eye(3), np.eye(2)
    Qf = sla.solve_discrete_are(A, B, Q, R)
    mpc = TrackingMPC(A, B, Q, R, Qf, 6, np.ones(2), 0.7 * np.ones(2), Reference.zero(3, 2), fallback=None)
    ua = np.array([0.1, -0.2])
    for _ in range(5):
        x = rng.standard_normal(3)
        g = mpc.solve(0, x, ua).grad
        h = 1e-6
        fd = np.array([(mpc.clone().solve(0, x + h * e, ua).value - mpc.clone().solve(0, x - h * e, ua).value) / (2 * h) for e in np.eye(3)])
        assert np.allclose(g, fd, rtol=1e-5, atol=1e-6)


def test_first_input_constraint_includes_adaptive_input(paper_plant):
    A, B = paper_plant
    Qf = sla.solve_discrete_are(A, B, np.eye(2), np.eye(1))
    mpc = TrackingMPC(A, B, np.eye(2), np.eye(1), Qf, 20, [np.pi / 4], [0.2854], Reference.zero(2, 1))
    x = np.array([0.5, 1.0])  # far away: the MPC saturates
    for ua in (0.4, -0.4, 0.0):
        sol = mpc.solve(0, x, np.array([ua]))
        assert abs(sol.u[0, 0] + ua) <= np.pi / 4 + 1e-12
        assert np.all(np.abs(sol.u[1:]) <= 0.2854 + 1e-12)
    # Saturated at the far state: the first input sits on its shifted bound.
    assert sol.u[0, 0] == pytest.approx(-np.pi / 4, abs=1e-9)


@pytest.mark.parametrize("d,m", [(2, 1), (4, 2)])
def test_loop_path_in_shifted_variables_equals_the_direct_problem(d, m):
    """solve_applied (|v_0| <= u_max, u^a in the linear term) against solve (u^a in the bounds)."""
    rng = np.random.default_rng(11 + d)
    A, B = random_stabilisable(rng, d, m)
    Q, R = np.eye(d), np.eye(m)
    Qf = sla.solve_discrete_are(A, B, Q, R)
    mpc = TrackingMPC(A, B, Q, R, Qf, 10, np.ones(m), 0.6 * np.ones(m), Reference.zero(d, m), fallback=None)
    loop = mpc.clone()
    for _ in range(40):
        x = rng.standard_normal(d) * rng.choice([0.05, 1.0, 4.0])
        ua = rng.uniform(-0.4, 0.4, m)
        direct = mpc.solve(0, x, ua).u.reshape(-1)
        v = loop.solve_applied(0, x, ua)
        assert np.allclose(v[:m] - ua, direct[:m], atol=1e-9)
        assert np.allclose(v[m:], direct[m:], atol=1e-9)
        assert np.allclose(loop.solve_inputs(0, x, ua), direct, atol=1e-9)


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_the_loop_inputs_lie_in_their_box_exactly(solver):
    """The solvers meet the bounds to their tolerance only; the loop's inputs are projected onto the box, so that
    |u_t| <= u_max and |u_(t+i|t)| <= u' hold exactly (no tolerance), also under heavy saturation."""
    rng = np.random.default_rng(11)
    A, B = random_stabilisable(rng, 3, 2)
    Q, R = np.eye(3), np.eye(2)
    Qf = sla.solve_discrete_are(A, B, Q, R)
    N = 10
    u_max = np.array([0.7, 0.4])
    u_prime = np.array([0.5, 0.3])
    mpc = TrackingMPC(A, B, Q, R, Qf, N, u_max, u_prime, Reference.zero(3, 2), solver=solver)
    at_bound = 0
    for _ in range(40):
        x = rng.standard_normal(3) * rng.choice([1.0, 10.0, 100.0])
        ua = rng.uniform(-1, 1, 2) * (u_max - u_prime)
        v = mpc.solve_applied(0, x, ua).reshape(N, 2)
        assert np.all(np.abs(v[0]) <= u_max)
        assert np.all(np.abs(v[1:]) <= u_prime)
        at_bound += int(np.sum(np.abs(v[1:]) == u_prime))
    assert at_bound > 0  # the bounds are active in these trials


@pytest.mark.parametrize("d,m,solver", [(2, 1, "daqp"), (3, 2, "daqp"), (2, 1, "osqp")])
def test_values_at_are_bitwise_the_values_of_solve_in_turn(d, m, solver):
    """values_at (the judge's many solves) against solve(t, x, u^a).value one by one on a second MPC of the
    same data: the same QPs in the same order, so every value is the same double, on a moving reference (t
    before and after N_g), saturated and unsaturated states."""
    rng = np.random.default_rng(5 + d)
    A, B = random_stabilisable(rng, d, m)
    Q, R = np.eye(d), 2.0 * np.eye(m)
    Qf = sla.solve_discrete_are(A, B, Q, R)
    Ng = 6
    ref = Reference(x=np.vstack([np.linspace(1.0, 0.0, Ng + 1)[:, None] * np.ones(d)]),
                    u=rng.uniform(-0.1, 0.1, (Ng, m)), cost=0.0)
    mpc = TrackingMPC(A, B, Q, R, Qf, 8, np.ones(m), 0.6 * np.ones(m), ref, solver=solver)
    one, many = mpc.clone(), mpc.clone()
    n = 60
    ts = np.sort(rng.integers(0, 3 * Ng, n))
    xs = rng.standard_normal((n, d)) * rng.choice([0.01, 1.0, 10.0], (n, 1))
    uas = rng.uniform(-0.3, 0.3, (n, m))
    expected = np.array([one.solve(int(t), x, ua).value for t, x, ua in zip(ts, xs, uas)])
    got = many.values_at(ts, xs, uas)
    assert got.shape == (n,) and np.array_equal(got.view(np.int64), expected.view(np.int64))
    assert many.values_at(ts[:0], xs[:0], uas[:0]).shape == (0,)


def test_the_loop_path_with_its_fixed_box_is_bitwise_the_path_that_passes_the_box_every_step():
    """solve_applied gives DAQP only the new f (its box never changes): the same inputs, bit for bit, as
    updating the bounds every step, over a saturating run."""
    from controller.qp import FallbackBoxQP

    rng = np.random.default_rng(3)
    A, B = random_stabilisable(rng, 3, 2)
    Q, R = np.eye(3), np.eye(2)
    Qf = sla.solve_discrete_are(A, B, Q, R)
    mpc = TrackingMPC(A, B, Q, R, Qf, 10, np.array([0.7, 0.4]), np.array([0.5, 0.3]), Reference.zero(3, 2))
    other = mpc.clone()
    qp = FallbackBoxQP("daqp", "osqp")
    qp.setup(other.H, other.N * other.m)
    for _ in range(200):
        x = rng.standard_normal(3) * rng.choice([0.1, 1.0, 10.0, 100.0])
        ua = rng.uniform(-0.2, 0.2, 2)
        v = mpc.solve_applied(0, x, ua)
        f = other._Fxa @ np.concatenate([x, ua]) + other._fref[0]
        z = np.clip(qp.solve_z(f, other._lb_v.copy(), other._ub_v.copy()), other._lb_v, other._ub_v)
        assert np.array_equal(v, z)
