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
