"""The shipped GP: small, loadable, and reproduced by its recorded recipe."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from platoonmpc.gp.data import nominal_fingerprint
from platoonmpc.gp.defaults import (RECIPE_BLAS_CORETYPE, RECIPE_EXCITATION, RECIPE_SEED,
                                    RECIPE_TRAIN, collect_default, default_model_path,
                                    default_nominal, load_default)
from platoonmpc.gp.files import GPModelError
from platoonmpc.gp.sparse import SparseGP
from platoonmpc.gp.train import dataset_digest
from platoonmpc.vehicle import PAPER_CAR, NominalModel


def test_shipped_model_is_small_and_records_its_recipe():
    path = default_model_path()
    assert path.stat().st_size < 200_000
    gp = load_default(default_nominal())
    assert len(gp.inducing_) <= 100
    meta = gp.metadata_
    assert meta["nominal"] == nominal_fingerprint(default_nominal())
    assert meta["train_config"] == RECIPE_TRAIN.model_dump()
    assert meta["dataset"]["seed"] == RECIPE_SEED
    assert meta["dataset"]["excitation"] == RECIPE_EXCITATION.model_dump(mode="json")
    assert gp.regressor == RECIPE_TRAIN.regressor == "lagged"


def test_shipped_model_refuses_another_nominal_model():
    with pytest.raises(GPModelError, match="Ts"):
        load_default(NominalModel(PAPER_CAR, Ts=0.05))


def _probe():
    rng = np.random.default_rng(0)
    u = np.c_[rng.uniform(-1, 1, 200), rng.normal(0, 0.05, 200)]
    return np.c_[rng.uniform(5, 35, 200), rng.normal(0, 0.5, 200), rng.normal(0, 0.3, 200),
                 u, u + rng.normal(0, 0.05, (200, 2))]


def _assert_same_model(rebuilt, shipped, names, atol_scale=1e-8):
    """Same arrays, and the same predictions at 200 probe points to ``rtol`` 1e-5 or
    ``atol_scale`` × the output's largest magnitude."""
    for name in names:
        np.testing.assert_allclose(getattr(rebuilt, name), getattr(shipped, name), rtol=1e-6,
                                   atol=1e-9, err_msg=name)
    z = _probe()
    for a, b in zip(rebuilt.predict(z, return_jacobian=True), shipped.predict(z, return_jacobian=True)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=atol_scale * np.abs(b).max())


def test_recipe_data_and_posterior_reproduce_the_shipped_model():
    """The recipe's dataset is the shipped model's, and so is its posterior (fast part)."""
    shipped = load_default()
    data = collect_default()
    assert dataset_digest(data) == shipped.metadata_["dataset_sha256"]
    rebuilt = SparseGP.load(default_model_path())
    z = data.regressors(rebuilt.regressor)
    rebuilt.z_mean_, rebuilt.z_scale_ = z.mean(axis=0), np.maximum(z.std(axis=0), 1e-6)
    rebuilt.y_mean_ = data.targets.mean(axis=0)
    rebuilt.y_scale_ = np.maximum(data.targets.std(axis=0), 1e-9)
    Zs = (z - rebuilt.z_mean_) / rebuilt.z_scale_
    Ys = (data.targets - rebuilt.y_mean_) / rebuilt.y_scale_
    post = [rebuilt._posterior(Zs, Ys[:, j], j) for j in range(3)]
    rebuilt.alpha_, rebuilt.w_ = np.array([p[0] for p in post]), np.array([p[1] for p in post])
    # the posterior solved anew from the data (not the training run's own factorisation):
    # its near-zero outputs agree to ~1e-9 absolute, 1e-7 of the output's scale
    _assert_same_model(rebuilt, shipped, ("z_mean_", "z_scale_", "y_mean_", "y_scale_"),
                       atol_scale=1e-7)


_REBUILD = """
import sys
from threadpoolctl import threadpool_info
from platoonmpc.gp.defaults import build_default
arch = [i.get("architecture") for i in threadpool_info() if i.get("internal_api") == "openblas"]
print("ARCH", arch[0] if arch else None)
build_default().save(sys.argv[1])
"""


@pytest.mark.slow
def test_recipe_reproduces_the_shipped_model(tmp_path):
    """Full re-run of collect + train (about a minute): every fitted array, on the OpenBLAS
    kernels the shipped file was made with (gp/defaults.py notes: the fit's last bits
    depend on them), in a child process since OpenBLAS picks its kernels at load time."""
    if "avx512f" not in Path("/proc/cpuinfo").read_text(errors="replace"):
        pytest.skip(f"the shipped fit's {RECIPE_BLAS_CORETYPE} kernels need AVX-512")
    out = tmp_path / "rebuilt.npz"
    env = dict(os.environ, OPENBLAS_CORETYPE=RECIPE_BLAS_CORETYPE)
    proc = subprocess.run([sys.executable, "-c", _REBUILD, str(out)], env=env,
                          capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    if f"ARCH {RECIPE_BLAS_CORETYPE}" not in proc.stdout:   # an OpenBLAS without them
        pytest.skip(f"this OpenBLAS did not load its {RECIPE_BLAS_CORETYPE} kernels: "
                    f"{proc.stdout.strip()!r}")
    _assert_same_model(SparseGP.load(out), load_default(),
                       ("z_mean_", "z_scale_", "inducing_", "signal_var_", "lengthscales_",
                        "noise_var_", "alpha_"))


def test_mean_expression_gives_eqs_6_7_in_the_linearised_predictor():
    import casadi as ca

    from platoonmpc.gp.data import B_D

    gp, nom = load_default(), default_nominal()
    x, u, p = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("p", 2)
    xn = nom.f_disc(x, u) + ca.DM(B_D) @ gp.mean_expr(ca.vertcat(x[3:6], u, p))   # eq. (5)
    f = ca.Function("g", [x, u, p], [ca.jacobian(xn, x), ca.jacobian(xn, u), ca.jacobian(xn, p)])
    x0, u0, p0 = np.array([3.0, -1.0, 0.4, 22.0, 0.3, 0.1]), np.array([0.2, 0.02]), [0.1, 0.01]
    Ax, Au, Ap = (np.asarray(m) for m in f(x0, u0, p0))
    _, A, B = (np.asarray(m) for m in nom.f_disc_jac(x0, u0))
    J = gp.predict(np.r_[x0[3:6], u0, p0], return_jacobian=True)[2][0]
    np.testing.assert_allclose(Ax, A + B_D @ J[:, :3] @ B_D.T, atol=1e-10)
    np.testing.assert_allclose(Au, B + B_D @ J[:, 3:5], atol=1e-10)
    np.testing.assert_allclose(Ap, B_D @ J[:, 5:], atol=1e-12)
