"""SparseGP against scikit-learn's exact GP, finite differences and its own files."""

import json
import warnings

import casadi as ca
import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from platoonmpc.errors import PlatoonMPCError
from platoonmpc.gp.evidence import neg_log_evidence
from platoonmpc.gp.files import GPModelError
from platoonmpc.gp.sparse import SparseGP

SPAN = np.array([10.0, 1.0, 0.5, 1.0, 0.2])
CENTRE = np.array([20.0, 0.0, 0.0, 0.0, 0.0])


def _truth(Z):
    return np.c_[np.sin(Z[:, 0] / 5) + 0.3 * Z[:, 3],
                 Z[:, 1] * Z[:, 4] * 5 + np.sin(3 * Z[:, 2]),
                 np.cos(3 * Z[:, 2]) * Z[:, 3]]


def _data(n, seed, noise=0.05):
    rng = np.random.default_rng(seed)
    Z = CENTRE + SPAN * rng.uniform(-1, 1, (n, 5))
    return Z, _truth(Z) + noise * rng.standard_normal((n, 3))


@pytest.fixture(scope="module")
def small():
    return _data(40, 0)


@pytest.fixture(scope="module")
def fitted():
    Z, Y = _data(400, 1)
    gp = SparseGP(n_inducing=30, n_hyper=200, random_state=3)
    return gp.fit(Z, Y, metadata={"nominal": {"Ts": 0.1}})


def _sklearn_exact(gp, Z, Y, j):
    """Exact GP with the sparse model's hyper-parameters, in input/output units."""
    ys2 = gp.y_scale_[j] ** 2
    kernel = (ConstantKernel(gp.signal_var_[j] * ys2, "fixed")
              * RBF(gp.lengthscales_[j] * gp.z_scale_, "fixed")
              + WhiteKernel(gp.noise_var_[j] * ys2, "fixed"))
    return GaussianProcessRegressor(kernel, optimizer=None, alpha=0.0).fit(Z, Y[:, j] - gp.y_mean_[j])


@pytest.mark.parametrize("method", ["fitc", "dtc"])
def test_inducing_equal_training_points_is_the_exact_gp(small, method):
    Z, Y = small
    gp = SparseGP(inducing=Z, method=method).fit(Z, Y)
    Zt, _ = _data(25, 7)
    mu, var_latent = gp.predict(Zt)
    _, var_noisy = gp.predict(Zt, include_noise=True)
    for j in range(3):
        ref = _sklearn_exact(gp, Z, Y, j)
        m_ref, s_ref = ref.predict(Zt, return_std=True)   # std includes the white noise
        noise = gp.noise_var_[j] * gp.y_scale_[j] ** 2
        scale = np.abs(Y[:, j]).max()
        np.testing.assert_allclose(mu[:, j], m_ref + gp.y_mean_[j], atol=1e-5 * scale)
        np.testing.assert_allclose(var_noisy[:, j], s_ref**2, rtol=1e-4, atol=1e-8 * scale**2)
        np.testing.assert_allclose(var_latent[:, j], np.maximum(s_ref**2 - noise, 0),
                                   rtol=1e-3, atol=1e-6 * scale**2)


def test_subset_hyperparameters_are_sklearn_marginal_likelihood_optimum(small):
    Z, Y = small
    gp = SparseGP(inducing=Z, n_iter=0).fit(Z, Y)
    Zs = (Z - gp.z_mean_) / gp.z_scale_
    warnings.simplefilter("ignore", ConvergenceWarning)
    for j in range(3):
        ys = (Y[:, j] - gp.y_mean_[j]) / gp.y_scale_[j]
        kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(5), (1e-2, 1e3)) \
            + WhiteKernel(1e-2, (1e-8, 1.0))
        ref = GaussianProcessRegressor(kernel, random_state=0).fit(Zs, ys)
        theta = np.log(np.r_[gp.signal_var_[j], gp.lengthscales_[j], gp.noise_var_[j]])
        assert ref.log_marginal_likelihood(theta) == pytest.approx(
            ref.log_marginal_likelihood_value_, rel=1e-9)


@pytest.mark.parametrize("method", ["fitc", "dtc"])
def test_evidence_gradient_matches_finite_differences(method):
    Z, Y = _data(50, 2)
    Z = (Z - CENTRE) / SPAN
    U = np.random.default_rng(4).normal(0, 0.7, (9, 5))
    theta = np.r_[0.3, np.log([0.6, 1.2, 0.9, 2.0, 1.5]), np.log(0.05)]
    _, dtheta, dU = neg_log_evidence(theta, U, Z, Y[:, 1], method)
    f = lambda th, u: neg_log_evidence(th, u, Z, Y[:, 1], method)[0]
    h = 1e-6
    fd_theta = [(f(theta + h * e, U) - f(theta - h * e, U)) / (2 * h) for e in np.eye(7)]
    np.testing.assert_allclose(dtheta, fd_theta, rtol=1e-6, atol=1e-7)
    fd_U = np.zeros_like(U)
    for idx in np.ndindex(*U.shape):
        e = np.zeros_like(U)
        e[idx] = h
        fd_U[idx] = (f(theta, U + e) - f(theta, U - e)) / (2 * h)
    np.testing.assert_allclose(dU, fd_U, rtol=1e-6, atol=1e-7)


def test_fitc_evidence_with_all_points_inducing_is_exact_marginal_likelihood(small):
    Z, Y = small
    gp = SparseGP(inducing=Z, n_iter=0).fit(Z, Y)
    Zs, ys = (Z - gp.z_mean_) / gp.z_scale_, (Y[:, 0] - gp.y_mean_[0]) / gp.y_scale_[0]
    theta = np.log(np.r_[gp.signal_var_[0], gp.lengthscales_[0], gp.noise_var_[0]])
    kernel = ConstantKernel(1.0) * RBF(np.ones(5)) + WhiteKernel(1.0)
    ref = GaussianProcessRegressor(kernel, optimizer=None, alpha=0.0).fit(Zs, ys)
    F = neg_log_evidence(theta, Zs, Zs, ys, "fitc")[0]
    # only the objective's constant jitter (1e-6 σ²_f on K_uu) separates the two
    assert F == pytest.approx(-ref.log_marginal_likelihood(theta), rel=1e-4)


@pytest.mark.parametrize("method", ["fitc", "dtc"])
def test_evidence_fit_improves_on_the_subset_optimum(method):
    Z, Y = _data(400, 1)
    kw = dict(n_inducing=20, n_hyper=60, method=method, random_state=3)
    start = SparseGP(n_iter=0, **kw).fit(Z, Y)
    fitted = SparseGP(n_iter=50, inducing_iter=20, **kw).fit(Z, Y)
    assert np.all(np.array(fitted.metadata_["neg_log_evidence"])
                  < np.array(start.metadata_["neg_log_evidence"]))
    assert not np.allclose(fitted.inducing_, start.inducing_)
    Zt, _ = _data(500, 11)
    for gp in (start, fitted):
        gp.rmse_ = np.sqrt(np.mean((gp.predict(Zt)[0] - _truth(Zt)) ** 2, axis=0))
    assert np.all(fitted.rmse_ < 1.1 * start.rmse_)


def test_sparse_fit_generalises(fitted):
    Zt, _ = _data(500, 11)
    mu, var = fitted.predict(Zt, include_noise=True)
    truth = _truth(Zt)
    rmse = np.sqrt(np.mean((mu - truth) ** 2, axis=0))
    assert np.all(rmse < 0.25 * truth.std(axis=0))
    assert fitted.inducing_.shape == (30, 5)
    assert np.all(var > 0)


def test_mean_jacobian_matches_finite_differences(fitted):
    Zt, _ = _data(6, 5)
    _, _, J = fitted.predict(Zt, return_jacobian=True)
    h = 1e-4 * SPAN
    for d in range(5):
        e = np.zeros(5)
        e[d] = h[d]
        fd = (fitted.predict(Zt + e)[0] - fitted.predict(Zt - e)[0]) / (2 * h[d])
        np.testing.assert_allclose(J[:, :, d], fd, rtol=1e-5, atol=1e-6 * np.abs(J).max())


@pytest.mark.parametrize("sym", [ca.SX, ca.MX])
def test_casadi_mean_expression_equals_numpy(fitted, sym):
    z = sym.sym("z", 5)
    mu = fitted.mean_expr(z)
    f = ca.Function("f", [z], [mu, ca.jacobian(mu, z)])
    Zt, _ = _data(5, 9)
    m_np, _, J_np = fitted.predict(Zt, return_jacobian=True)
    for i, zi in enumerate(Zt):
        m_ca, J_ca = f(zi)
        np.testing.assert_allclose(np.asarray(m_ca).ravel(), m_np[i], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.asarray(J_ca), J_np[i], rtol=1e-10, atol=1e-13)
    m_f, J_f = fitted.mean_function()(Zt[0])
    np.testing.assert_allclose(np.asarray(J_f), J_np[0], rtol=1e-10, atol=1e-13)


def test_save_load_roundtrip_identical(fitted, tmp_path):
    path = fitted.save(tmp_path / "model.npz")
    gp = SparseGP.load(path, expect={"Ts": 0.1})
    Zt, _ = _data(50, 13)
    for a, b in zip(fitted.predict(Zt, return_jacobian=True), gp.predict(Zt, return_jacobian=True)):
        np.testing.assert_array_equal(a, b)
    assert gp.metadata_["nominal"] == {"Ts": 0.1}
    assert not list(tmp_path.glob("*.tmp"))


def _rewrite(src, dst, **changes):
    with np.load(src) as npz:
        data = {k: npz[k] for k in npz.files}
    header = json.loads(str(data["header"]))
    for key, value in changes.items():
        if key == "header":
            header.update(value)
        elif value is None:
            data.pop(key)
        else:
            data[key] = value
    data["header"] = np.array(json.dumps(header))
    np.savez(dst, **data)
    return dst


@pytest.mark.parametrize("change, message", [
    ({"header": {"version": 99}}, "version 99"),
    ({"header": {"format": "something-else"}}, "format"),
    ({"alpha": None}, "'alpha' is missing"),
    ({"alpha": np.ones((3, 7))}, "'alpha' has shape"),
    ({"lengthscales": np.full((3, 5), np.nan)}, "NaN"),
    ({"noise_var": -np.ones(3)}, "'noise_var' must be positive"),
])
def test_bad_model_files_raise_clear_errors(fitted, tmp_path, change, message):
    good = fitted.save(tmp_path / "good.npz")
    bad = _rewrite(good, tmp_path / "bad.npz", **change)
    with pytest.raises(GPModelError, match=message):
        SparseGP.load(bad)


def test_corrupt_missing_and_mismatched_files(fitted, tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(GPModelError, match="not a readable"):
        SparseGP.load(junk)
    with pytest.raises(GPModelError, match="not found"):
        SparseGP.load(tmp_path / "absent.npz")
    good = fitted.save(tmp_path / "good.npz")
    with pytest.raises(GPModelError, match=r"nominal Ts=0.1.*uses 0.05"):
        SparseGP.load(good, expect={"Ts": 0.05})
    assert issubclass(GPModelError, PlatoonMPCError)


def test_version_1_files_load_as_paper_models(fitted, tmp_path):
    good = fitted.save(tmp_path / "good.npz")
    old = _rewrite(good, tmp_path / "old.npz", header={"version": 1, "regressor": None})
    gp = SparseGP.load(old)
    assert gp.regressor == "paper" and gp.input_names == ("vx", "vy", "omega", "D", "delta")
    np.testing.assert_array_equal(gp.predict(_data(5, 3)[0])[0], fitted.predict(_data(5, 3)[0])[0])


def test_lagged_models_take_seven_inputs(tmp_path):
    rng = np.random.default_rng(2)
    Z = rng.normal(size=(200, 7))
    Y = np.c_[np.sin(Z[:, 0]), Z[:, 3] - Z[:, 5], Z[:, 4] - Z[:, 6]]   # lag-like outputs
    gp = SparseGP(n_inducing=20, n_hyper=100, n_iter=10, regressor="lagged").fit(Z, Y)
    assert gp.inducing_.shape == (20, 7) and gp.lengthscales_.shape == (3, 7)
    with pytest.raises(ValueError, match="'lagged' regressor"):
        gp.predict(Z[:, :5])
    with pytest.raises(ValueError, match="7×1"):
        gp.mean_expr(ca.SX.sym("z", 5))
    with pytest.raises(ValueError, match=r"\(n, 7\)"):
        SparseGP(regressor="lagged").fit(Z[:, :5], Y)
    back = SparseGP.load(gp.save(tmp_path / "lag.npz"))
    assert back.regressor == "lagged"
    np.testing.assert_array_equal(back.predict(Z[:5])[0], gp.predict(Z[:5])[0])
    bad = _rewrite(tmp_path / "lag.npz", tmp_path / "bad.npz", header={"regressor": "paper"})
    with pytest.raises(GPModelError, match="'paper' regressor"):
        SparseGP.load(bad)


def test_configuration_is_validated():
    with pytest.raises(ValueError, match="n_inducing"):
        SparseGP(n_inducing=101)
    with pytest.raises(ValueError, match="method"):
        SparseGP(method="vfe")
    with pytest.raises(ValueError, match="regressor"):
        SparseGP(regressor="future")
    with pytest.raises(RuntimeError, match="not fitted"):
        SparseGP().predict(np.zeros(5))


def test_fit_runs_single_threaded_whatever_the_caller_set(monkeypatch):
    """k-means, the subset hyper-parameter fit and the evidence optimisation all see one
    BLAS/OpenMP thread (reproducible across thread counts); the caller's setting returns."""
    from threadpoolctl import threadpool_info, threadpool_limits

    import platoonmpc.gp.sparse as sparse

    seen = []
    real_kmeans_select, real_max = SparseGP._select_inducing, sparse.maximise_evidence

    def threads():
        return {i["num_threads"] for i in threadpool_info()}

    def select(self, Zs):
        seen.append(threads())
        return real_kmeans_select(self, Zs)

    def maximise(*args):
        seen.append(threads())
        return real_max(*args)

    monkeypatch.setattr(SparseGP, "_select_inducing", select)
    monkeypatch.setattr(sparse, "maximise_evidence", maximise)
    Z, Y = _data(200, 5)
    with threadpool_limits(2):
        SparseGP(n_inducing=20, n_hyper=60, n_iter=5, random_state=0).fit(Z, Y)
        after = threads()
    assert seen == [{1}, {1}]
    assert 2 in after
