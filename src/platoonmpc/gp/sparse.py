"""Sparse GP residual model d(z) of the GP-augmented predictor, paper eqs. (3)–(7).

The regressor z is eq. (4)'s ``"paper"`` z ∈ R⁵ or the ``"lagged"`` z ∈ R⁷ that adds
the previous command (:data:`platoonmpc.gp.data.REGRESSORS`); d = dim z below.

One independent GP per output (the residuals of v_x, v_y, ω), each with a squared-
exponential ARD kernel

    k_j(a, b) = σ²_f,j exp(−½ Σ_d (a_d − b_d)² / ℓ²_j,d)

on standardised inputs ``(z − z_mean)/z_scale`` and standardised outputs. Hyper-parameters
(σ²_f, ℓ, noise σ²_n) start at the exact marginal-likelihood optimum of a random training
subset (scikit-learn's :class:`~sklearn.gaussian_process.GaussianProcessRegressor`) and
then maximise the evidence of the sparse model itself on all training data (FITC, or the
VFE bound for DTC; :mod:`platoonmpc.gp.evidence`), optionally together with the inducing
points. The subset optimum alone is fragile: it fits structure (with the paper's z, the
actuator-lag part of the residual, which z does not see) that M inducing points cannot
carry.
The posterior uses ``M`` inducing points shared by the outputs (k-means centres of the
standardised inputs, or given ones) with the FITC or DTC/SoR approximation (Quiñonero-
Candela & Rasmussen, JMLR 2005): with Λ = diag(K_ff − Q_ff) + σ²_n I (FITC) or σ²_n I
(DTC) and Σ = (K_uu + K_uf Λ⁻¹ K_fu)⁻¹,

    μ(z) = k_u(z)ᵀ α,                 α = Σ K_uf Λ⁻¹ y,
    σ²(z) = k(z, z) − k_u(z)ᵀ W k_u(z), W = K_uu⁻¹ − Σ.

With inducing points equal to the training points both reduce to the exact GP.

The CasADi expressions of the posterior (mean, closed-form Jacobian, variance) used by
the controller are in :mod:`platoonmpc.gp.symbolic`.

Model file (``.npz``, see :mod:`platoonmpc.gp.files`), header ``format =
"platoonmpc-sparse-gp"``, ``version = 2``, with keys ``method``, ``regressor``,
``input_names``, ``output_names``, ``metadata`` (training provenance: dataset seed and
metadata, nominal model fingerprint, versions) and ``config`` (constructor arguments);
arrays (standardised units, M inducing points, 3 outputs, d inputs): ``z_mean (d)``,
``z_scale (d)``, ``y_mean (3)``, ``y_scale (3)``, ``inducing (M, d)``, ``signal_var (3)``,
``lengthscales (3, d)``, ``noise_var (3)``, ``alpha (3, M)``, ``w_packed (3, M(M+1)/2)``
(upper triangle of W, row major). Version-1 files (no ``regressor`` key) are read as
``"paper"`` models.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from scipy.linalg import cho_solve, cholesky, solve_triangular
from threadpoolctl import threadpool_limits

from ..records import software_versions
from . import symbolic
from .data import REGRESSORS, check_kind
from .evidence import maximise_evidence
from .files import GPModelError, read_npz, write_npz_atomic

ND = 3
OUTPUT_NAMES = ("d_vx", "d_vy", "d_omega")
FORMAT = "platoonmpc-sparse-gp"
VERSION = 2
# Shortest standardised length-scale: M ≤ 100 inducing points in 5-D are ~1.5 standard
# deviations apart, so a shorter length-scale fitted on the exact subset (it appears when
# the subset interpolates structure the regressor does not see) could not be represented
# by the sparse posterior and only makes it overconfident.
_ELL_MIN = 0.3
_JITTERS = (1e-10, 1e-8, 1e-6, 1e-4)  # relative to σ²_f, tried in turn for chol(K_uu)


def se_ard(a: np.ndarray, b: np.ndarray, signal_var: float, lengthscales: np.ndarray) -> np.ndarray:
    """Squared-exponential ARD kernel matrix k(a_i, b_j), ``a`` (n, d), ``b`` (m, d)."""
    d = (a[:, None, :] - b[None, :, :]) / lengthscales
    return signal_var * np.exp(-0.5 * np.einsum("nmd,nmd->nm", d, d))


def _bounds(nz: int) -> np.ndarray:
    """L-BFGS-B box of θ = [log σ²_f, log ℓ (nz), log σ²_n] for the sparse-evidence fit."""
    return np.log([(1e-3, 1e3)] + [(_ELL_MIN, 1e3)] * nz + [(1e-8, 1.0)])


class SparseGP:
    """Three-output sparse GP of the one-step velocity residual on a regressor z (eq. 4).

    Parameters
    ----------
    n_inducing : int
        Number of inducing points M (1–100), chosen by k-means on the standardised inputs.
    regressor : {"paper", "lagged"}
        Which z the model takes (:data:`~platoonmpc.gp.data.REGRESSORS`): eq. (4)'s
        [v_x, v_y, ω, D, δ], or that plus the previous command [D_prev, δ_prev].
    inducing : array-like (M, d), optional
        Fixed inducing points in input units instead of k-means (then ``n_inducing`` is
        ignored).
    method : {"fitc", "dtc"}
        Sparse posterior approximation.
    n_hyper : int
        Size of the random training subset whose exact marginal likelihood is maximised.
    n_restarts : int
        Extra random restarts of the hyper-parameter optimiser.
    random_state : int
        Seed for the subset, k-means and restarts (fits are deterministic given it).
    n_iter : int
        L-BFGS-B iterations maximising each output's sparse evidence over all training
        data from the subset optimum (0 keeps the subset optimum).
    inducing_iter : int
        Further L-BFGS-B iterations moving the (k-means) inducing points jointly with
        all hyper-parameters (0: the inducing points stay at the k-means centres; given
        ``inducing`` are never moved).

    Attributes
    ----------
    z_mean_, z_scale_ : ndarray (d,)
        Input standardisation (input units: m/s, m/s, rad/s, 1, rad[, 1, rad]).
    y_mean_, y_scale_ : ndarray (3,)
        Output standardisation (m/s, m/s, rad/s per step).
    inducing_ : ndarray (M, d)
        Inducing points, standardised.
    signal_var_, lengthscales_, noise_var_ : ndarray (3,), (3, d), (3,)
        Kernel hyper-parameters per output, standardised units.
    alpha_ : ndarray (3, M)
        Mean weights; ``w_`` ndarray (3, M, M) the variance matrix W per output.
    metadata_ : dict
        Provenance given to :meth:`fit`, the final negative log evidence per output
        (``neg_log_evidence``, nats) and library versions.
    """

    def __init__(self, n_inducing: int = 100, inducing=None, method: str = "fitc",
                 n_hyper: int = 1000, n_restarts: int = 0, random_state: int = 0,
                 n_iter: int = 100, inducing_iter: int = 0, regressor: str = "paper"):
        self.regressor = check_kind(regressor)
        if method not in ("fitc", "dtc"):
            raise ValueError(f"method must be 'fitc' or 'dtc', got {method!r}")
        if inducing is None and not 1 <= int(n_inducing) <= 100:
            raise ValueError(f"n_inducing must be in [1, 100], got {n_inducing}")
        self.n_inducing = int(n_inducing)
        self.inducing = None if inducing is None else np.asarray(inducing, float)
        self.method = method
        self.n_hyper = int(n_hyper)
        self.n_restarts = int(n_restarts)
        self.random_state = int(random_state)
        self.n_iter = int(n_iter)
        self.inducing_iter = int(inducing_iter)

    @property
    def input_names(self) -> tuple[str, ...]:
        """Names of the regressor entries (``REGRESSORS[self.regressor]``)."""
        return REGRESSORS[self.regressor]

    @property
    def n_inputs(self) -> int:
        """d = dim z: 5 (``"paper"``) or 7 (``"lagged"``)."""
        return len(self.input_names)

    # -- learning ----------------------------------------------------------------------
    def fit(self, Z, Y, metadata: dict[str, Any] | None = None) -> "SparseGP":
        """Fit hyper-parameters and the sparse posterior.

        Parameters
        ----------
        Z : array-like (n, d)
            Regressors of kind ``self.regressor`` (e.g.
            ``ResidualDataset.regressors(self.regressor)``).
        Y : array-like (n, 3)
            Residual targets B_d⁺(x⁺ − f_nom(x, u)) (m/s, m/s, rad/s).
        metadata : dict, optional
            JSON-serialisable provenance stored with the model.

        The whole fit runs with one BLAS and one OpenMP thread, whatever the process's
        setting (a controller limits BLAS, the user may not): threaded reductions round
        differently per thread count, and k-means and L-BFGS-B amplify that, so only a
        fixed count makes the result reproducible across machines and callers.
        """
        with threadpool_limits(1):
            return self._fit(Z, Y, metadata)

    def _fit(self, Z, Y, metadata: dict[str, Any] | None) -> "SparseGP":
        Z, Y = _check_xy(Z, Y, self.n_inputs)
        rng = np.random.default_rng(self.random_state)
        self.z_mean_ = Z.mean(axis=0)
        self.z_scale_ = np.maximum(Z.std(axis=0), 1e-6)
        self.y_mean_ = Y.mean(axis=0)
        self.y_scale_ = np.maximum(Y.std(axis=0), 1e-9)
        Zs = (Z - self.z_mean_) / self.z_scale_
        Ys = (Y - self.y_mean_) / self.y_scale_
        self.inducing_ = self._select_inducing(Zs)
        sub = rng.choice(len(Zs), size=min(len(Zs), self.n_hyper), replace=False)
        hyper = [self._fit_hyper(Zs[sub], Ys[sub, j]) for j in range(ND)]
        theta = np.log([np.r_[sf2, ell, sn2] for sf2, ell, sn2 in hyper])
        theta, self.inducing_, evidence = maximise_evidence(
            theta, self.inducing_, Zs, Ys, _bounds(self.n_inputs), self.method, self.n_iter,
            self.inducing_iter if self.inducing is None else 0)
        self.signal_var_, self.noise_var_ = np.exp(theta[:, 0]), np.exp(theta[:, -1])
        self.lengthscales_ = np.exp(theta[:, 1:-1])
        post = [self._posterior(Zs, Ys[:, j], j) for j in range(ND)]
        self.alpha_ = np.array([p[0] for p in post])
        self.w_ = np.array([p[1] for p in post])
        self.metadata_ = {**(metadata or {}), "n_train": len(Zs),
                          "neg_log_evidence": evidence.tolist(), "versions": software_versions()}
        return self

    def _select_inducing(self, Zs: np.ndarray) -> np.ndarray:
        if self.inducing is not None:
            nz = self.n_inputs
            if self.inducing.ndim != 2 or self.inducing.shape[1] != nz:
                raise ValueError(f"inducing must have shape (M, {nz}), got {self.inducing.shape}")
            return (self.inducing - self.z_mean_) / self.z_scale_
        if len(Zs) <= self.n_inducing:
            return Zs.copy()
        from sklearn.cluster import KMeans

        km = KMeans(n_clusters=self.n_inducing, n_init=3, random_state=self.random_state)
        return km.fit(Zs).cluster_centers_

    def _fit_hyper(self, Zs: np.ndarray, ys: np.ndarray) -> tuple[float, np.ndarray, float]:
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

        kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(Zs.shape[1]), (_ELL_MIN, 1e3))
                  + WhiteKernel(1e-2, (1e-8, 1.0)))
        gpr = GaussianProcessRegressor(kernel, n_restarts_optimizer=self.n_restarts,
                                       random_state=self.random_state)
        with warnings.catch_warnings():
            # a length-scale at its upper bound just means an irrelevant input
            warnings.simplefilter("ignore", ConvergenceWarning)
            gpr.fit(Zs, ys)
        k = gpr.kernel_
        return float(k.k1.k1.constant_value), np.asarray(k.k1.k2.length_scale, float), \
            float(k.k2.noise_level)

    def _posterior(self, Zs: np.ndarray, ys: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
        sf2, ell, sn2 = self.signal_var_[j], self.lengthscales_[j], self.noise_var_[j]
        U = self.inducing_
        M = len(U)
        eye = np.eye(M)
        L = _jittered_cholesky(se_ard(U, U, sf2, ell), sf2)
        V = solve_triangular(L, se_ard(U, Zs, sf2, ell), lower=True)        # L⁻¹ K_uf
        if self.method == "fitc":
            lam = np.maximum(sf2 - np.einsum("mn,mn->n", V, V), 0.0) + sn2
        else:
            lam = np.full(len(Zs), sn2)
        V_lam = V / lam
        LB = cholesky(eye + V_lam @ V.T, lower=True)                       # B = I + V Λ⁻¹ Vᵀ
        alpha = solve_triangular(L.T, cho_solve((LB, True), V_lam @ ys), lower=False)
        L_inv = solve_triangular(L, eye, lower=True)
        W = L_inv.T @ (eye - cho_solve((LB, True), eye)) @ L_inv            # K_uu⁻¹ − Σ
        return alpha, 0.5 * (W + W.T)

    # -- inference ---------------------------------------------------------------------
    def predict(self, Z, include_noise: bool = False, return_jacobian: bool = False):
        """Posterior mean, variance and optionally the mean's Jacobian at ``Z``.

        Parameters
        ----------
        Z : array-like (n, d) or (d,)
            Regressors of kind ``self.regressor``.
        include_noise : bool
            Add the learnt noise variance (predictive variance of a new residual, used
            for calibration); otherwise the latent variance Σ_d^GP of eq. (8).
        return_jacobian : bool
            Also return J = ∂μ/∂z (analytic; J_t of eqs. 6–7).

        Returns
        -------
        mean : ndarray (n, 3)
            μ_GP(z) (eq. 5) in m/s, m/s, rad/s per step.
        var : ndarray (n, 3)
            Diagonal of Σ_d^GP(z) (outputs are independent).
        jac : ndarray (n, 3, d), only if ``return_jacobian``
        """
        self._check_fitted()
        Z = np.atleast_2d(np.asarray(Z, float))
        if Z.shape[1:] != (self.n_inputs,):
            raise ValueError(f"Z must have shape (n, {self.n_inputs}) for the "
                             f"{self.regressor!r} regressor, got {Z.shape}")
        Zs = (Z - self.z_mean_) / self.z_scale_
        diff = Zs[:, None, :] - self.inducing_[None, :, :]                  # (n, M, d)
        scaled = diff[None] / self.lengthscales_[:, None, None, :]          # (3, n, M, d)
        K = self.signal_var_[:, None, None] * np.exp(-0.5 * (scaled * scaled).sum(axis=-1))
        mean_s = np.einsum("jnm,jm->jn", K, self.alpha_)
        var_s = self.signal_var_[:, None] - np.einsum("jnm,jnm->jn", K @ self.w_, K)
        var_s = np.maximum(var_s, 0.0)
        if include_noise:
            var_s = var_s + self.noise_var_[:, None]
        mean = self.y_mean_ + self.y_scale_ * mean_s.T
        var = self.y_scale_**2 * var_s.T
        if not return_jacobian:
            return mean, var
        # ∂k/∂z_s = −k (z_s − u)/ℓ²; chain rule through both standardisations
        dk = -(K * self.alpha_[:, None, :])[..., None] * scaled / self.lengthscales_[:, None, None, :]
        jac = dk.sum(axis=2).transpose(1, 0, 2) * self.y_scale_[None, :, None] / self.z_scale_
        return mean, var, jac

    def mean_expr(self, z):
        """The posterior mean μ_GP(z) (3×1) as a CasADi expression of ``z`` (d×1, SX or MX).

        Embedding it in the discrete dynamics gives the GP-corrected predictor (5), and
        CasADi's Jacobian of that predictor then contains B_d J_t of eqs. (6)–(7).
        """
        self._check_fitted()
        return symbolic.mean_expr(self, self._check_sym(z))

    def var_expr(self, z):
        """Latent posterior variance diag Σ_d^GP(z) (3×1) as a CasADi expression of ``z``.

        σ²_j(z) = y²_scale,j (σ²_f,j − k_u,j(z)ᵀ W_j k_u,j(z)), clipped at 0, for FITC and
        DTC alike (the matrix W of the module notes); the noise-free variance that enters
        the covariance recursion (8), equal to ``predict(z)[1]``.
        """
        self._check_fitted()
        return symbolic.var_expr(self, self._check_sym(z))

    def mean_function(self) -> ca.Function:
        """CasADi ``Function`` z (d) -> (mu (3), J (3×d)) of the posterior mean (eqs. 5–7)."""
        z = ca.SX.sym("z", self.n_inputs)
        mu = self.mean_expr(z)
        return ca.Function("gp_mean", [z], [mu, ca.jacobian(mu, z)], ["z"], ["mu", "J"])

    def variance_factors(self) -> list[np.ndarray]:
        """R_jᵀ (upper triangular, M × M) with W_j = R_j R_jᵀ, per output (cached).

        W_j = L⁻ᵀ (I − B⁻¹) L⁻¹ is positive semi-definite (definite in practice); should
        round-off make it indefinite, the smallest working jitter ε max|W_j| I is added.
        """
        if getattr(self, "_w_factors", None) is None:
            self._w_factors = [_jittered_cholesky(W, float(np.abs(W).max()), (0.0, 1e-14, 1e-12))
                               .T for W in self.w_]
        return self._w_factors

    def _check_sym(self, z):
        if z.shape != (self.n_inputs, 1):
            raise ValueError(f"z must be {self.n_inputs}×1 for the {self.regressor!r} "
                             f"regressor, got {z.shape[0]}×{z.shape[1]}")
        return z

    # -- persistence -------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the model to ``path`` (``.npz``, format in the module docstring); atomic."""
        self._check_fitted()
        iu = np.triu_indices(len(self.inducing_))
        header = {
            "format": FORMAT, "version": VERSION, "method": self.method,
            "regressor": self.regressor,
            "input_names": list(self.input_names), "output_names": list(OUTPUT_NAMES),
            "metadata": self.metadata_,
            "config": {"n_inducing": len(self.inducing_), "method": self.method,
                       "n_hyper": self.n_hyper, "n_restarts": self.n_restarts,
                       "random_state": self.random_state, "n_iter": self.n_iter,
                       "inducing_iter": self.inducing_iter, "regressor": self.regressor},
        }
        arrays = {name: getattr(self, name + "_") for name in _ARRAYS if name != "w_packed"}
        arrays["w_packed"] = self.w_[:, iu[0], iu[1]]
        return write_npz_atomic(path, header, arrays)

    @classmethod
    def load(cls, path: str | Path, expect: dict[str, Any] | None = None) -> "SparseGP":
        """Read a model written by :meth:`save`, validating version, shapes and values.

        Parameters
        ----------
        path : path-like
            Model file.
        expect : dict, optional
            Entries that ``metadata["nominal"]`` of the file must equal (e.g. the
            fingerprint of the nominal model the controller uses); a difference raises.

        Raises
        ------
        GPModelError
            Naming the file and what is wrong.
        """
        header, a = read_npz(path, FORMAT, (1, VERSION), _ARRAYS, GPModelError)
        kind = header.get("regressor", "paper") if header["version"] > 1 else "paper"
        if kind not in REGRESSORS:
            raise GPModelError(f"{path}: unknown regressor {kind!r}; expected one of "
                               f"{sorted(REGRESSORS)}")
        M, NZ = a["inducing"].shape[0], len(REGRESSORS[kind])
        shapes = {"z_mean": (NZ,), "z_scale": (NZ,), "y_mean": (ND,), "y_scale": (ND,),
                  "inducing": (M, NZ), "signal_var": (ND,), "lengthscales": (ND, NZ),
                  "noise_var": (ND,), "alpha": (ND, M), "w_packed": (ND, M * (M + 1) // 2)}
        for name, shape in shapes.items():
            if a[name].shape != shape:
                raise GPModelError(f"{path}: array '{name}' has shape {a[name].shape}, "
                                   f"expected {shape} for {M} inducing points and the "
                                   f"{kind!r} regressor")
        for name in ("z_scale", "y_scale", "signal_var", "lengthscales", "noise_var"):
            if np.any(a[name] <= 0):
                raise GPModelError(f"{path}: array '{name}' must be positive")
        if header.get("method") not in ("fitc", "dtc"):
            raise GPModelError(f"{path}: unknown method {header.get('method')!r}")
        meta = header.get("metadata", {})
        for key, want in (expect or {}).items():
            got = meta.get("nominal", {}).get(key)
            if got != want:
                raise GPModelError(f"{path}: model was trained for nominal {key}={got!r}, "
                                   f"but this controller uses {want!r}")
        cfg = header.get("config", {})
        gp = cls(n_inducing=M, method=header["method"], n_hyper=cfg.get("n_hyper", 1000),
                 n_restarts=cfg.get("n_restarts", 0), random_state=cfg.get("random_state", 0),
                 n_iter=cfg.get("n_iter", 0), inducing_iter=cfg.get("inducing_iter", 0),
                 regressor=kind)
        for name in _ARRAYS:
            if name != "w_packed":
                setattr(gp, name + "_", a[name].astype(float))
        w = np.zeros((ND, M, M))
        iu = np.triu_indices(M)
        w[:, iu[0], iu[1]] = a["w_packed"]
        w[:, iu[1], iu[0]] = a["w_packed"]
        gp.w_ = w
        gp.metadata_ = meta
        return gp

    def _check_fitted(self) -> None:
        if not hasattr(self, "alpha_"):
            raise RuntimeError("SparseGP is not fitted; call fit() or SparseGP.load()")


_ARRAYS = {"z_mean": 1, "z_scale": 1, "y_mean": 1, "y_scale": 1, "inducing": 2,
           "signal_var": 1, "lengthscales": 2, "noise_var": 1, "alpha": 2, "w_packed": 2}


def _jittered_cholesky(K: np.ndarray, scale: float, jitters=_JITTERS) -> np.ndarray:
    """Lower Cholesky factor of K + ε scale I with the smallest ε of ``jitters`` that works."""
    for eps in jitters:
        try:
            return cholesky(K + eps * scale * np.eye(len(K)), lower=True)
        except np.linalg.LinAlgError:
            continue
    raise np.linalg.LinAlgError("inducing-point kernel matrix is not positive definite")


def _check_xy(Z, Y, nz: int) -> tuple[np.ndarray, np.ndarray]:
    Z = np.asarray(Z, float)
    Y = np.asarray(Y, float)
    if Z.ndim != 2 or Z.shape[1] != nz:
        raise ValueError(f"Z must have shape (n, {nz}), got {Z.shape}")
    if Y.shape != (len(Z), ND):
        raise ValueError(f"Y must have shape ({len(Z)}, {ND}), got {Y.shape}")
    if len(Z) < 2:
        raise ValueError("need at least 2 training samples")
    if not (np.all(np.isfinite(Z)) and np.all(np.isfinite(Y))):
        raise ValueError("Z and Y must be finite")
    return Z, Y
