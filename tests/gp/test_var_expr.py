"""The CasADi variance expression of the sparse GP against its NumPy ``predict``."""

import casadi as ca
import numpy as np
import pytest

from platoonmpc.gp.sparse import SparseGP


@pytest.fixture(scope="module", params=["fitc", "dtc"])
def fitted(request):
    rng = np.random.default_rng(3)
    Z = rng.uniform(-1, 1, (300, 5)) * [10, 1, 0.5, 1, 0.2] + [20, 0, 0, 0, 0]
    Y = np.column_stack([np.sin(Z[:, 0] / 5), Z[:, 1] * Z[:, 4], np.cos(Z[:, 2])])
    Y += 0.01 * rng.standard_normal(Y.shape)
    return SparseGP(n_inducing=25, method=request.param, n_hyper=150).fit(Z, Y)


@pytest.mark.parametrize("sym", [ca.SX, ca.MX])
def test_var_expression_equals_latent_predict_variance(fitted, sym):
    z = sym.sym("z", 5)
    f = ca.Function("v", [z], [fitted.var_expr(z)])
    rng = np.random.default_rng(4)
    # inside the data and far outside it
    Zq = np.vstack([rng.uniform(-1, 1, (20, 5)) * [10, 1, 0.5, 1, 0.2] + [20, 0, 0, 0, 0],
                    [[200.0, 5.0, 3.0, 1.0, 0.3]]])
    _, var = fitted.predict(Zq)
    got = np.array([np.asarray(f(zq)).ravel() for zq in Zq])
    prior = fitted.signal_var_ * fitted.y_scale_**2
    # σ²_f − kᵀWk cancels in floating point where the data are dense: compare at the
    # round-off level of the prior variance
    np.testing.assert_allclose(got, var, rtol=1e-9, atol=1e-7 * prior.max())
    assert np.all(got[:-1] < 0.5 * prior)       # the data do reduce the variance


def test_batched_form_equals_predict_mean_jacobian_and_variance(fitted):
    """The controller's form (gp/symbolic.py, "batched form"): exponents as one product
    with G, scale c_j(z), products with C_j, then posterior_from_products — against the
    NumPy posterior, inside the data and far outside it."""
    from platoonmpc.gp.symbolic import (kernel_exponents, log_scale, posterior_from_products,
                                        product_factors)
    rng = np.random.default_rng(5)
    Zq = np.vstack([rng.uniform(-1, 1, (20, 5)) * [10, 1, 0.5, 1, 0.2] + [20, 0, 0, 0, 0],
                    [[60.0, 3.0, 1.5, 1.0, 0.3]]])
    M, d = fitted.inducing_.shape
    Kt = np.exp(np.column_stack([Zq, np.ones(len(Zq))]) @ kernel_exponents(fitted))
    V = np.einsum("njm,jmc->njc", Kt.reshape(len(Zq), 3, M), product_factors(fitted))
    z, v, q = ca.SX.sym("z", d), ca.SX.sym("v", 3, M + 1 + d), ca.SX.sym("q", 3)
    c = ca.exp(log_scale(fitted, z))
    mu, J, var = posterior_from_products(fitted, z, c * v[:, M], ca.repmat(c, 1, d) * v[:, M + 1:],
                                         c * c * q)
    f = ca.Function("b", [z, v, q], [mu, J, var])
    got = [f(zq, Vq, np.sum(Vq[:, :M] ** 2, axis=1)) for zq, Vq in zip(Zq, V)]
    mu_w, var_w, J_w = fitted.predict(Zq, return_jacobian=True)
    scale = np.abs(fitted.alpha_).sum(axis=1) * fitted.signal_var_ * fitted.y_scale_
    np.testing.assert_allclose([np.asarray(g[0]).ravel() for g in got], mu_w, rtol=1e-9,
                               atol=1e-13 * scale.max())
    np.testing.assert_allclose([np.asarray(g[1]) for g in got], J_w, rtol=1e-9,
                               atol=1e-12 * scale.max())
    prior = fitted.signal_var_ * fitted.y_scale_**2
    np.testing.assert_allclose([np.asarray(g[2]).ravel() for g in got], var_w, rtol=1e-9,
                               atol=1e-7 * prior.max())
