"""The MIMO path's foundations (issue 16): the benchmark's metric, the discrete state space, the FRM from
orthogonal multisines and the frequency-domain subspace fit, on a 3 x 3 system written with scipy apart
from the fit."""
import numpy as np
import pytest
from scipy import signal

from piezo_control.core.metrics import benchmark_rmse
from piezo_control.core.models.mimo import DiscreteStateSpace, simulate_periodic
from piezo_control.tools.identification.mimo_fd import excited_lines, fd_subspace, frm


def _true_system(seed=0, n=6):
    """A stable 3 x 3 discrete system from three continuous modes (scipy's ZOH), written apart from the fit."""
    rng = np.random.default_rng(seed)
    fs = 6400.0
    A = np.zeros((n, n))
    for i, (f, z) in enumerate(((300.0, 0.05), (900.0, 0.1), (2100.0, 0.03))):
        wn = 2 * np.pi * f
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[0, 1], [-wn * wn, -2 * z * wn]]
    B = rng.standard_normal((n, 3)) * 1e3
    C = rng.standard_normal((3, n)) * 1e3
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, np.zeros((3, 3))), 1 / fs, method="zoh")
    return Ad, Bd, Cd, Dd


def _orthogonal_multisine(N, lines, R=6, P=2, seed=1):
    """R realisations of 3 random-phase multisines, in groups of 3 made orthogonal by the 3-point DFT matrix."""
    rng = np.random.default_rng(seed)
    T = np.exp(-2j * np.pi * np.outer(np.arange(3), np.arange(3)) / 3)
    u = np.zeros((N, 3, R, P))
    for g in range(R // 3):
        spec = np.zeros((N // 2 + 1, 3), complex)
        spec[lines] = np.exp(2j * np.pi * rng.random((lines.size, 3)))
        for j in range(3):
            X = np.zeros((N // 2 + 1, 3), complex)
            X[lines] = spec[lines] * T[:, j][None, :]
            x = np.fft.irfft(X, n=N, axis=0)
            x /= x.std()
            u[:, :, 3 * g + j, :] = x[:, :, None]
    return u


def test_benchmark_rmse_is_nonlinear_benchmarks_rmse_averaged():
    """Per channel np.sqrt(np.mean(e**2, axis=0)) after n_init (the package's RMSE), averaged over
    realisations and periods, then outputs."""
    rng = np.random.default_rng(3)
    y = rng.standard_normal((500, 3, 4, 2))
    p = y + rng.standard_normal(y.shape) * np.array([0.1, 0.2, 0.3])[None, :, None, None]
    fig, per = benchmark_rmse(y, p)
    ref = np.sqrt(np.mean((p[100:] - y[100:]) ** 2, axis=0))            # (3, 4, 2)
    np.testing.assert_allclose(per, ref.mean(axis=(1, 2)), rtol=1e-12)
    assert fig == pytest.approx(ref.mean(axis=(1, 2)).mean(), rel=1e-12)
    assert per[0] < per[1] < per[2]
    with pytest.raises(ValueError, match="one shape"):
        benchmark_rmse(y, p[:, :2])


def test_the_state_space_steps_as_it_runs_and_refuses_an_unstable_one():
    A, B, C, D = _true_system()
    m = DiscreteStateSpace(A, B, C, D)
    U = np.random.default_rng(2).standard_normal((300, 3))
    a = m.run(U)
    m.reset()
    b = np.array([m.step(x) for x in U])
    np.testing.assert_allclose(a, b, atol=1e-9 * np.abs(a).max())
    m.reset()
    c = np.vstack([m.run(U[:120]), m.run(U[120:])])
    np.testing.assert_allclose(c, a, atol=1e-9 * np.abs(a).max())
    with pytest.raises(ValueError, match="not stable"):
        DiscreteStateSpace(1.01 * np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="D must be"):
        DiscreteStateSpace(A, B, C, np.zeros((2, 3)))


def test_frm_and_subspace_recover_a_system_they_do_not_share_code_with():
    """Noise-free orthogonal multisines through scipy's dlsim in steady state: the FRM is the true response
    at the excited lines, and the order-6 subspace model reproduces it (and a held-out realisation's time
    response) to the precision the data determines."""
    N, fs = 1024, 6400.0
    lines = excited_lines(N, fs, 3000.0)
    A, B, C, D = _true_system()
    true = DiscreteStateSpace(A, B, C, D)
    u = _orthogonal_multisine(N, lines)
    y = np.empty_like(u)
    for r in range(u.shape[2]):                # three periods from rest, keep the last two (steady state)
        _, yy, _ = signal.dlsim((A, B, C, D, 1.0), np.tile(u[:, :, r, 0], (3, 1)))
        y[:, :, r, 0], y[:, :, r, 1] = yy[N:2 * N], yy[2 * N:]
    w = 2 * np.pi * lines / N
    G = frm(u, y, lines)
    Gt = true.frequency_response(w)
    scale = np.abs(Gt).max()
    assert np.max(np.abs(G - Gt)) < 1e-6 * scale
    model = fd_subspace(G, w, 6, q=10)
    assert np.max(np.abs(model.frequency_response(w) - Gt)) < 1e-6 * scale
    ut = _orthogonal_multisine(N, lines, R=3, seed=7)
    fig, _ = benchmark_rmse(simulate_periodic(true, ut, warmup=N), simulate_periodic(model, ut, warmup=N))
    assert fig < 1e-6 * np.abs(simulate_periodic(true, ut, warmup=N)).max()
    # too low an order cannot: the measured misfit grows by orders of magnitude
    low = fd_subspace(G, w, 2, q=10)
    assert np.max(np.abs(low.frequency_response(w) - Gt)) > 1e-2 * scale
    with pytest.raises(ValueError, match="realisations"):
        frm(u[:, :, :2], y[:, :, :2], lines)
