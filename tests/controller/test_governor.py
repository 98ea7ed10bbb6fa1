"""The reference governor (e:reference_governor)."""

from __future__ import annotations

import daqp
import numpy as np
import pytest

from controller.governor import GovernorInfeasible, solve_governor
from controller.tracking_mpc import condense


def _box(lo, hi):
    d = len(lo)
    return np.vstack([np.eye(d), -np.eye(d)]), np.concatenate([hi, -np.asarray(lo)])


def condensed_governor(A, B, Q, R, x0, N, lo, hi, u_r):
    """The same problem condensed and solved by DAQP (an independent method)."""
    d, m = B.shape
    Phi, Gamma = condense(A, B, N)
    # Cost over x_0..x_{N-1}: rows 0..N-2 of the prediction are x_1..x_{N-1}.
    Qbar = np.kron(np.eye(N), Q)
    Qbar[-d:, -d:] = 0.0
    Rbar = np.kron(np.eye(N), R)
    H = 2 * (Gamma.T @ Qbar @ Gamma + Rbar)
    f = 2 * Gamma.T @ Qbar @ Phi @ x0
    rows_x = []
    b_hi, b_lo = [], []
    for i in range(N - 1):
        rows_x.append(Gamma[i * d:(i + 1) * d])
        b_hi.append(hi - Phi[i * d:(i + 1) * d] @ x0)
        b_lo.append(lo - Phi[i * d:(i + 1) * d] @ x0)
    A_eq = Gamma[-d:]
    b_eq = -Phi[-d:] @ x0
    Aall = np.vstack(rows_x + [A_eq])
    bu = np.concatenate([np.tile(u_r, N)] + b_hi + [b_eq])
    bl = np.concatenate([np.tile(-u_r, N)] + b_lo + [b_eq])
    sense = np.zeros(bu.size, dtype=np.int32)
    sense[-d:] = 5
    z, fval, flag, info = daqp.solve(H, f, Aall, bu, bl, sense)
    assert flag == 1
    return z.reshape(N, m)


def test_governor_respects_sets_and_reaches_zero(paper_plant):
    A, B = paper_plant
    lo, hi = np.array([-np.pi / 6, -np.pi / 3]) + 0.05, np.array([np.pi / 6, np.pi / 3]) - 0.05
    F, g = _box(lo, hi)
    x0 = np.array([np.pi / 30, np.pi / 12])
    u_r = np.array([0.285])
    ref = solve_governor(A, B, np.eye(2), np.eye(1), x0, 80, F, g, u_r)
    assert ref.x.shape == (81, 2) and ref.u.shape == (80, 1)
    assert np.all(ref.x[:-1] <= hi + 1e-7) and np.all(ref.x[:-1] >= lo - 1e-7)
    assert np.all(np.abs(ref.u) <= u_r + 1e-12)
    assert np.allclose(ref.x[0], x0)
    assert np.all(ref.x[-1] == 0.0)
    # Dynamics hold along the reference, and re-simulating the inputs ends at 0.
    assert np.allclose(ref.x[1:], ref.x[:-1] @ A.T + ref.u @ B.T, atol=1e-7)
    u_daqp = condensed_governor(A, B, np.eye(2), np.eye(1), x0, 80, lo, hi, u_r)
    assert np.max(np.abs(ref.u - u_daqp)) < 1e-5
    # Zero after the horizon (e:reference_signal).
    assert np.all(ref.states(78, 6)[3:] == 0) and np.all(ref.inputs(79, 4)[1:] == 0)


def test_governor_infeasible_when_horizon_too_short(paper_plant):
    """The paper plant cannot reach 0 from x0 in 40 steps with |u| <= 0.285 (DESIGN section 4)."""
    A, B = paper_plant
    F, g = _box(np.array([-np.pi / 6, -np.pi / 3]), np.array([np.pi / 6, np.pi / 3]))
    with pytest.raises(GovernorInfeasible, match="infeasible"):
        solve_governor(A, B, np.eye(2), np.eye(1), np.array([np.pi / 30, np.pi / 12]), 40, F, g, np.array([0.285]))


def test_governor_feasibility_threshold_matches_field_notes(paper_plant):
    """x_N = 0 infeasible below 55 steps at u' = 0.285, feasible at 55 (FIELD-NOTES)."""
    A, B = paper_plant
    F, g = _box(np.array([-np.pi / 6, -np.pi / 3]), np.array([np.pi / 6, np.pi / 3]))
    x0 = np.array([np.pi / 30, np.pi / 12])
    solve_governor(A, B, np.eye(2), np.eye(1), x0, 55, F, g, np.array([0.285]))
    with pytest.raises(GovernorInfeasible):
        solve_governor(A, B, np.eye(2), np.eye(1), x0, 54, F, g, np.array([0.285]))


def test_a_reused_governor_problem_solves_each_start_and_set_anew(paper_plant):
    """One compiled problem per (A, B, Q, R, N, F): new starts and bounds only set its parameters. Each answer
    equals DAQP on the condensed problem, and an infeasible solve after a feasible one (and back) is seen."""
    import controller.governor as G

    A, B = paper_plant
    G._PROBLEMS.clear()
    lo, hi = np.array([-np.pi / 6, -np.pi / 3]), np.array([np.pi / 6, np.pi / 3])
    F, _ = _box(lo, hi)
    Q, R = np.diag([1.0, 0.5]), np.eye(1) * 2.0
    cases = [(np.array([np.pi / 30, np.pi / 12]), 1.0, 0.285), (np.array([-0.1, 0.3]), 0.9, 0.3),
             (np.array([0.2, -0.4]), 1.0, 0.4)]
    for x0, shrink, u in cases:
        ref = solve_governor(A, B, Q, R, x0, 70, F, np.concatenate([hi, -lo]) * shrink, np.array([u]))
        u_daqp = condensed_governor(A, B, Q, R, x0, 70, lo * shrink, hi * shrink, np.array([u]))
        assert np.max(np.abs(ref.u - u_daqp)) < 1e-5 and np.allclose(ref.x[0], x0)
        with pytest.raises(GovernorInfeasible):
            solve_governor(A, B, Q, R, x0, 70, F, np.concatenate([hi, -lo]) * shrink, np.array([1e-3]))
    assert len(G._PROBLEMS) == 1
