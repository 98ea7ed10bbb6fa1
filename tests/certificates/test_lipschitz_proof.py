"""The proven LipSDP bound (certificates.lipschitz, lipsdp_ipm, float_psd) against independent references.

References that share no code with the proof: numpy eigenvalues and exact
rational LDL^T (certificates.exact) for the PSD check; an mpmath eigenvalue
computation at 60 digits of the LMI written out here; Jacobians by central
differences of the network's own forward pass (controller.network) and
gradient ascent on them; closed forms (one neuron, orthogonal ReLU layers);
a plain cvxpy model solved by Clarabel.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import mpmath
import numpy as np
import pytest

from certificates import float_psd, lipsdp_ipm
from certificates.exact import exact_psd
from certificates.lipschitz import (
    SLOPES,
    _interval_collapse,
    check_lipsdp_certificate,
    empirical_lipschitz,
    lipsdp_neuron,
    network_lipschitz,
    spectral_norm_product,
    verify_lipsdp_certificate,
)
from controller.network import FeatureNetwork, init_weights

ROOT = Path(__file__).resolve().parents[2]


def _net(layers, seed, scale=3.0):
    return tuple((scale * W, scale * b) for W, b in init_weights(layers, np.random.default_rng(seed)))


# --------------------------------------------------------------------------- the PSD proof alone


def _with_spectrum(ev, rng):
    Q, _ = np.linalg.qr(rng.normal(size=(len(ev), len(ev))))
    A = (Q * ev) @ Q.T
    return 0.5 * (A + A.T)


def test_prove_psd_agrees_with_eigenvalues_and_never_proves_an_indefinite_matrix():
    rng = np.random.default_rng(0)
    proven = refused = 0
    for _ in range(300):
        n = int(rng.integers(1, 40))
        ev = rng.uniform(0.1, 10.0, size=n)
        ev[0] = rng.choice([1e-3, 1e-6, -1e-6, -1e-9, -1e-12, -1e-3])
        A = _with_spectrum(ev, rng)
        lam_min = np.linalg.eigvalsh(A).min()
        res = float_psd.prove_psd(A)
        if lam_min < -1e-10:
            assert not res.holds, (n, lam_min)
            refused += 1
        if lam_min > 1e-5:
            assert res.holds, (n, lam_min, res.reason)
            proven += 1
        if res.holds:
            assert res.margin > 0
    assert proven > 30 and refused > 100


def test_prove_psd_never_proves_a_singular_or_indefinite_matrix_exactly_checked():
    """Integer matrices G G^T of rank n - 1 are exactly singular: positive definiteness must not be proven; the
    same plus a tiny multiple of I is exactly positive definite and may or may not be (never wrongly)."""
    rng = np.random.default_rng(1)
    for _ in range(80):
        n = int(rng.integers(2, 9))
        G = rng.integers(-3, 4, size=(n, n - 1)).astype(float)
        A = G @ G.T  # exact in floats (small integers)
        assert not float_psd.prove_psd(A).holds
        for eps in (1e-14, 1e-10, -1e-14):
            B = A + eps * np.eye(n)
            res = float_psd.prove_psd(B)
            if res.holds:
                assert exact_psd(B, strict=True).holds


def test_prove_psd_covers_every_matrix_of_the_interval():
    """diag(1, ..., 1, delta) with the last entry in [delta - eps, delta + eps]: positive definite for all of the
    interval only when eps < delta."""
    n = 12
    for delta, eps, expected in ((1e-3, 1e-6, True), (1e-3, 2e-3, False), (1e-6, 1e-6, False), (0.5, 0.49, True)):
        lo = np.eye(n)
        hi = np.eye(n)
        lo[-1, -1], hi[-1, -1] = delta - eps, delta + eps
        assert float_psd.prove_psd(lo, hi).holds is expected, (delta, eps)
    # an off-diagonal interval that contains an indefinite matrix: [[1, t], [t, 1]] with t up to 1.01
    lo = np.array([[1.0, 0.0], [0.0, 1.0]])
    hi = np.array([[1.0, 1.01], [1.01, 1.0]])
    assert not float_psd.prove_psd(lo, hi).holds
    hi = np.array([[1.0, 0.99], [0.99, 1.0]])
    assert float_psd.prove_psd(lo, hi).holds


def test_prove_psd_is_invariant_under_badly_scaled_diagonals():
    """D A D with D spanning 2^-400 .. 2^400 is proven when A is (the power-of-two scaling is exact)."""
    rng = np.random.default_rng(2)
    A = _with_spectrum(rng.uniform(0.5, 2.0, size=30), rng)
    assert float_psd.prove_psd(A).holds
    d = np.ldexp(1.0, rng.integers(-400, 400, size=30))
    B = d[:, None] * A * d[None, :]
    assert float_psd.prove_psd(B).holds
    C = B.copy()
    C[3, 3] = -C[3, 3]
    assert not float_psd.prove_psd(C).holds


def test_prove_psd_refuses_bad_input():
    with pytest.raises(ValueError):
        float_psd.prove_psd(np.array([[1.0, 2.0], [0.0, 1.0]]))
    assert not float_psd.prove_psd(np.array([[np.nan]])).holds
    assert not float_psd.prove_psd(np.array([[0.0]])).holds
    assert float_psd.prove_psd(np.zeros((0, 0))).holds


# --------------------------------------------------------------------------- independent witnesses of the bound


def _central_jacobians(weights, acts, X, h=1e-6):
    net = FeatureNetwork(weights, acts)
    d = X.shape[1]
    cols = []
    for i in range(d):
        e = np.zeros(d)
        e[i] = h
        cols.append((net.last_activation(X + e) - net.last_activation(X - e)) / (2 * h))
    return np.stack(cols, axis=-1)  # (n, n_L, d)


def _adversarial_lower_bound(weights, acts, d, seed, n=3000, width=6.0, steps=40):
    """max |J(x)|_2 over random points and a projected-free gradient ascent on |J(x) v|, J by central differences."""
    rng = np.random.default_rng(seed)
    X = width * (2 * rng.random((n, d)) - 1)
    J = _central_jacobians(weights, acts, X)
    norms = np.linalg.norm(J, 2, axis=(1, 2))
    best = float(norms.max())
    # ascent from the 10 best points: x <- x + step * grad of |J(x) v|^2 (finite differences), v the top singular
    for x in X[np.argsort(-norms)[:10]]:
        step = 0.05 * width
        cur = float(np.linalg.norm(_central_jacobians(weights, acts, x[None])[0], 2))
        for _ in range(steps):
            g = np.zeros(d)
            for i in range(d):
                e = np.zeros(d)
                e[i] = 1e-4
                up = np.linalg.norm(_central_jacobians(weights, acts, (x + e)[None])[0], 2)
                dn = np.linalg.norm(_central_jacobians(weights, acts, (x - e)[None])[0], 2)
                g[i] = (up - dn) / 2e-4
            if not np.any(g):
                break
            y = x + step * g / np.linalg.norm(g)
            val = float(np.linalg.norm(_central_jacobians(weights, acts, y[None])[0], 2))
            if val > cur:
                x, cur = y, val
            else:
                step *= 0.5
        best = max(best, cur)
    return best


ADVERSARIAL = [
    ([2, 5, 5, 3], ("relu", "relu", "tanh"), 10),
    ([2, 5, 5, 3], ("leaky_relu", "sigmoid", "tanh"), 11),
    ([3, 16, 16, 8], ("elu", "softplus", "sigmoid"), 12),
    ([3, 16, 16, 8], ("tanh", "identity", "tanh"), 13),
    ([2, 24, 24], ("leaky_relu", "leaky_relu"), 14),
    ([4, 32, 32], ("relu", "tanh"), 15),
]


@pytest.mark.parametrize("layers, acts, seed", ADVERSARIAL)
def test_proven_bound_beats_every_sampled_jacobian(layers, acts, seed):
    w = _net(layers, seed)
    res = lipsdp_neuron(w, acts)
    assert res.verified, res.method
    lower = _adversarial_lower_bound(w, acts, layers[0], seed)
    assert lower <= res.bound * (1 + 1e-6)  # central differences err by about h^2 |third derivative|
    emp = empirical_lipschitz(w, acts, -6 * np.ones(layers[0]), 6 * np.ones(layers[0]))
    assert emp <= res.bound
    assert res.bound <= spectral_norm_product(w, acts)


def _mp_lmi(weights, acts, rho, lam):
    """S = -M of LipSDP-Neuron in mpmath from the exact float values (networks without identity layers)."""
    d = weights[0][0].shape[1]
    sizes = [W.shape[0] for W, _ in weights]
    n = d + sum(sizes)
    S = mpmath.zeros(n, n)
    for i in range(d):
        S[i, i] = mpmath.mpf(rho)
    off_prev, off, r = 0, d, 0
    for (W, _), act in zip(weights, acts):
        a, b = (mpmath.mpf(v) for v in SLOPES[act])
        for i in range(W.shape[0]):
            li = mpmath.mpf(float(lam[r + i]))
            row = [mpmath.mpf(float(v)) for v in W[i]]
            k = off + i
            for p in range(W.shape[1]):
                S[off_prev + p, k] -= (a + b) * li * row[p]
                S[k, off_prev + p] -= (a + b) * li * row[p]
                for q in range(W.shape[1]):
                    S[off_prev + p, off_prev + q] += 2 * a * b * li * row[p] * row[q]
            S[k, k] += 2 * li
        r += W.shape[0]
        off_prev, off = off, off + W.shape[0]
    for k in range(off_prev, n):
        S[k, k] -= 1
    return S


@pytest.mark.parametrize("acts", [("tanh", "sigmoid"), ("leaky_relu", "relu"), ("elu", "tanh")])
def test_repaired_certificate_checked_in_60_digits(acts):
    w = _net([2, 4, 3], 20)
    res = lipsdp_neuron(w, acts)
    assert res.verified
    mpmath.mp.dps = 60
    ev = mpmath.eigsy(_mp_lmi(w, acts, res.rho, res.multipliers), eigvals_only=True)
    assert min(ev) > 0
    assert check_lipsdp_certificate(w, acts, res.rho, res.multipliers)  # exact rationals agree
    # the least rho of these multipliers, a little lower, is infeasible: seen in 60 digits and by both checks
    rho_min = lipsdp_ipm.best_rho(_interval_collapse(w, acts).problem, res.multipliers)
    low = rho_min * (1 - 1e-7)
    ev = mpmath.eigsy(_mp_lmi(w, acts, low, res.multipliers), eigvals_only=True)
    assert min(ev) < 0
    assert not verify_lipsdp_certificate(w, acts, low, res.multipliers).holds
    assert not check_lipsdp_certificate(w, acts, low, res.multipliers)


# --------------------------------------------------------------------------- closed forms


@pytest.mark.parametrize("act, slope", [("tanh", 1.0), ("sigmoid", 0.25), ("relu", 1.0), ("leaky_relu", 1.0)])
def test_one_neuron_closed_form(act, slope):
    """z = act(w^T x + b): Lip = slope |w| (at the steepest point), and LipSDP is exact: rho = lambda^2 s^2 |w|^2 /
    (2 lambda - 1) is least at lambda = 1."""
    w = np.array([[1.5, -2.0, 0.5]])
    exact = slope * float(np.linalg.norm(w))
    res = lipsdp_neuron(((w, np.zeros(1)),), (act,))
    assert res.verified
    assert exact <= res.bound <= exact * (1 + 1e-7)


@pytest.mark.parametrize("depth", [1, 2, 3])
def test_orthogonal_relu_layers_are_exact(depth):
    """ReLU layers with orthogonal weights: Lip = 1 (all neurons active for large biases) = LipSDP = product."""
    rng = np.random.default_rng(30 + depth)
    n = 24
    weights = []
    for _ in range(depth):
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        weights.append((Q, 50.0 * np.ones(n)))
    acts = ("relu",) * depth
    res = lipsdp_neuron(tuple(weights), acts)
    assert res.verified
    assert 1.0 <= res.bound <= 1.0 + 1e-7
    prod = spectral_norm_product(tuple(weights), acts)
    assert 1.0 <= prod <= 1.0 + 1e-12
    emp = empirical_lipschitz(tuple(weights), acts, -np.ones(n), np.ones(n), n_samples=200, n_ascent=2)
    assert emp == pytest.approx(1.0, rel=1e-12)


# --------------------------------------------------------------------------- the check can fail


def test_a_perturbed_certificate_is_rejected():
    w = _net([3, 16, 16, 8], 40)
    acts = ("tanh", "leaky_relu", "sigmoid")
    res = lipsdp_neuron(w, acts)
    assert res.verified and res.mix == 0.0
    lam = np.array(res.multipliers)
    assert verify_lipsdp_certificate(w, acts, res.rho, lam).holds
    problem = _interval_collapse(w, acts).problem
    rho_min = lipsdp_ipm.best_rho(problem, lam)
    for bad_rho, bad_lam in [
        (rho_min * (1 - 1e-6), lam),                     # below the least rho of these multipliers
        (res.rho, np.where(np.arange(lam.size) < 16, 0.5 * lam, lam)),  # a layer's multipliers halved
        (res.rho, np.where(np.arange(lam.size) == 20, 0.0, lam)),       # one multiplier dropped
        (res.rho, np.where(np.arange(lam.size) == 3, -1e-3, lam)),      # a negative multiplier
        (res.rho, np.where(np.arange(lam.size) == 3, np.nan, lam)),
    ]:
        proof = verify_lipsdp_certificate(w, acts, bad_rho, bad_lam)
        assert not proof.holds and proof.reason
        if np.all(np.isfinite(bad_lam)):
            M = -lipsdp_ipm.lmi_float(problem, bad_rho, bad_lam)
            assert np.linalg.eigvalsh(M).max() > 0 or np.any(bad_lam < 0)
    # the exact rational check agrees on the first two
    assert not check_lipsdp_certificate(w, acts, rho_min * (1 - 1e-6), lam)


def test_fallback_names_the_reason():
    w = _net([2, 5, 3], 41)
    res = lipsdp_neuron(w, ("tanh", "tanh"), inflations=())
    assert not res.verified and res.bound == spectral_norm_product(w, ("tanh", "tanh"))
    assert "no inflation tried" in res.method and "product" in res.method
    with pytest.raises(ValueError, match="unknown solver"):
        lipsdp_neuron(w, ("tanh", "tanh"), solver="MOSEK")


# --------------------------------------------------------------------------- solvers


def _clarabel_optimum(weights, acts):
    """sqrt(rho*) of a plain cvxpy model (no identity layers), written out here."""
    import cvxpy as cp

    d = weights[0][0].shape[1]
    sizes = [d] + [W.shape[0] for W, _ in weights]
    rho = cp.Variable()
    lams = [cp.Variable(n, nonneg=True) for n in sizes[1:]]
    K = len(sizes)
    blocks = [[np.zeros((sizes[i], sizes[j])) for j in range(K)] for i in range(K)]
    blocks[0][0] = rho * np.eye(d)
    for k, ((W, _), act, lam) in enumerate(zip(weights, acts, lams), start=1):
        a, b = SLOPES[act]
        T = cp.diag(lam)
        if a * b:
            blocks[k - 1][k - 1] = blocks[k - 1][k - 1] + 2 * a * b * (W.T @ T @ W)
        blocks[k][k - 1] = -(a + b) * (T @ W)
        blocks[k - 1][k] = -(a + b) * (W.T @ T)
        blocks[k][k] = blocks[k][k] + 2 * T
    blocks[-1][-1] = blocks[-1][-1] - np.eye(sizes[-1])
    S = cp.bmat(blocks)
    cp.Problem(cp.Minimize(rho), [0.5 * (S + S.T) >> 0]).solve(solver=cp.CLARABEL)
    return float(np.sqrt(rho.value))


@pytest.mark.parametrize("layers, acts, seed", [([2, 5, 5, 3], ("relu", "relu", "tanh"), 50),
                                                ([2, 8, 8], ("leaky_relu", "sigmoid"), 51),
                                                ([3, 12, 6], ("softplus", "elu"), 52)])
def test_interior_point_reaches_clarabel_and_every_solver_is_proven(layers, acts, seed):
    w = _net(layers, seed)
    opt = _clarabel_optimum(w, acts)
    res = lipsdp_neuron(w, acts)
    assert res.verified and res.bound == pytest.approx(opt, rel=1e-6)
    for solver in ("CLARABEL", "SCS"):
        other = lipsdp_neuron(w, acts, solver=solver)
        assert other.verified, other.method
        assert solver in other.method
        # a proven bound is never below the optimum, and the repair loses little
        assert opt * (1 - 1e-6) <= other.bound <= opt * 1.05


def test_a_network_of_256_hidden_neurons_is_proven():
    w = _net([8, 128, 128], 60, scale=2.0)
    acts = ("relu", "tanh")
    res = lipsdp_neuron(w, acts)
    assert res.verified, res.method
    assert res.bound < spectral_norm_product(w, acts)
    emp = empirical_lipschitz(w, acts, -3 * np.ones(8), 3 * np.ones(8), n_samples=500, n_ascent=3)
    assert emp <= res.bound


# --------------------------------------------------------------------------- determinism


_SCRIPT = """
import json, numpy as np
from controller.network import init_weights
from certificates.lipschitz import lipsdp_neuron
w = tuple((3 * W, 3 * b) for W, b in init_weights([3, 48, 24], np.random.default_rng(70)))
r = lipsdp_neuron(w, ("elu", "tanh"))
print(json.dumps([r.bound.hex(), r.rho.hex(), r.product.hex(), [float(v).hex() for v in r.multipliers], r.method]))
"""


def test_the_certificate_is_the_same_bytes_in_every_run_and_thread_setting():
    w = tuple((3 * W, 3 * b) for W, b in init_weights([3, 48, 24], np.random.default_rng(70)))
    a = lipsdp_neuron(w, ("elu", "tanh"))
    b = lipsdp_neuron(w, ("elu", "tanh"))
    strip = lambda r: {k: v for k, v in r.to_dict().items() if not k.endswith("_time_s")}  # noqa: E731
    assert json.dumps(strip(a)) == json.dumps(strip(b))
    here = json.dumps([a.bound.hex(), a.rho.hex(), a.product.hex(), [float(v).hex() for v in a.multipliers], a.method])
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "PYTHONPATH": str(ROOT)}
        out = subprocess.run([sys.executable, "-c", _SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                             timeout=600, check=True).stdout.strip()
        assert out == here, threads


def test_network_lipschitz_reports_the_proven_side():
    w = _net([2, 5, 5, 3], 80)
    acts = ("relu", "sigmoid", "tanh")
    out = network_lipschitz(w, acts, -np.ones(2), np.ones(2), n_samples=300, n_ascent=3)
    json.dumps(out)
    assert out["verified"] and out["sound"] == out["lipsdp"] <= out["product"]
    assert out["empirical"] <= out["sound"]
    assert "rigorous residual bound" in out["method"]


def test_degenerate_networks_fall_back_or_stay_sound():
    zero = ((np.zeros((3, 2)), np.zeros(3)), (np.zeros((2, 3)), np.zeros(2)))
    out = network_lipschitz(zero, ("relu", "tanh"), -np.ones(2), np.ones(2), n_samples=50, n_ascent=1)
    assert out["product"] == 0.0 and out["sound"] == 0.0 and out["empirical"] == 0.0
    bad = ((np.array([[np.nan, 1.0]]), np.zeros(1)),)
    res = lipsdp_neuron(bad, ("tanh",))
    assert not res.verified and res.bound == np.inf and "not finite" in res.method
    huge = ((np.array([[1e200, 1.0]]), np.zeros(1)), (np.array([[1e200]]), np.zeros(1)))
    res = lipsdp_neuron(huge, ("tanh", "tanh"))
    assert not res.verified and res.bound == np.inf
