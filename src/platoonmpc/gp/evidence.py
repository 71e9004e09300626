"""Sparse-GP marginal likelihood (FITC) and variational bound (VFE) with exact gradients.

For one output with standardised targets y (n), inputs Z (n, 5), inducing points U (M, 5)
and an SE-ARD kernel (σ²_f, ℓ, noise σ²_n), with Q = K_fu K_uu⁻¹ K_uf the objective is the
negative log evidence of the sparse approximation (Quiñonero-Candela & Rasmussen, JMLR
2005; Titsias, AISTATS 2009)

    F = ½ log|Q + Λ| + ½ yᵀ (Q + Λ)⁻¹ y + ½ n log 2π  [+ ½ tr(K_ff − Q)/σ²_n  (VFE)],

Λ = diag(K_ff − Q) + σ²_n I (FITC) or σ²_n I (VFE, whose posterior is the DTC one).
Everything is O(n M²) through B = I + V Λ⁻¹ Vᵀ, V = L⁻¹ K_uf, L = chol(K_uu).

The gradient first takes F's derivatives with respect to the kernel matrices — with
C = Q + Λ, β = C⁻¹ y, G = C⁻¹ − ββᵀ, P = K_uu⁻¹ K_uf and h the derivative of F along
diag(Q) through Λ or the trace term (h = −½ diag G for FITC, −1/(2σ²_n) for VFE):

    ∂F/∂K_uf = P G + 2 P diag(h),   ∂F/∂K_uu = −½ P G Pᵀ − P diag(h) Pᵀ,
    ∂F/∂K_ii = −h_i,                ∂F/∂σ²_n = ½ tr G  [− ½ tr(K_ff − Q)/σ⁴_n  (VFE)],

then the chain rule through the SE-ARD kernel to (log σ²_f, log ℓ, log σ²_n) and U.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_solve, cholesky, solve_triangular

JITTER = 1e-6
"""Relative jitter ε σ²_f I on K_uu inside the objective (constant, so F stays smooth)."""


def _se(a: np.ndarray, b: np.ndarray, sf2: float, ell: np.ndarray) -> np.ndarray:
    """SE-ARD kernel matrix through one matrix product (n M d memory would dominate)."""
    a, b = a / ell, b / ell
    d2 = (a * a).sum(axis=1)[:, None] + (b * b).sum(axis=1)[None, :] - 2.0 * a @ b.T
    return sf2 * np.exp(-0.5 * np.maximum(d2, 0.0))


def neg_log_evidence(theta: np.ndarray, U: np.ndarray, Z: np.ndarray, y: np.ndarray,
                     method: str = "fitc") -> tuple[float, np.ndarray, np.ndarray]:
    """Objective F of the module docstring, its gradient in θ and in U.

    Parameters
    ----------
    theta : ndarray (7,)
        ``[log σ²_f, log ℓ_1..5, log σ²_n]`` (standardised units).
    U : ndarray (M, 5)
        Inducing points (standardised).
    Z : ndarray (n, 5)
        Training inputs (standardised).
    y : ndarray (n,)
        Training targets (standardised).
    method : {"fitc", "dtc"}
        FITC evidence, or the VFE bound for the DTC posterior.

    Returns
    -------
    F : float
        Negative log evidence (nats).
    dtheta : ndarray (7,)
        ∂F/∂θ.
    dU : ndarray (M, 5)
        ∂F/∂U.
    """
    sf2, ell, sn2 = np.exp(theta[0]), np.exp(theta[1:-1]), np.exp(theta[-1])
    n, M = len(Z), len(U)
    eye = np.eye(M)
    Kuu = _se(U, U, sf2, ell) + JITTER * sf2 * eye
    Kuf = _se(U, Z, sf2, ell)
    L = cholesky(Kuu, lower=True)
    V = solve_triangular(L, Kuf, lower=True)
    q = np.einsum("mn,mn->n", V, V)
    vfe = method != "fitc"
    lam = np.full(n, sn2) if vfe else sf2 - q + sn2
    V_lam = V / lam
    LB = cholesky(eye + V_lam @ V.T, lower=True)
    c = solve_triangular(LB, V_lam @ y, lower=True)
    F = 0.5 * (np.log(lam).sum() + 2 * np.log(np.diag(LB)).sum() + y @ (y / lam) - c @ c
               + n * np.log(2 * np.pi))
    if vfe:
        F += 0.5 * (sf2 * n - q.sum()) / sn2
    beta = (y - V.T @ solve_triangular(LB.T, c, lower=False)) / lam          # C⁻¹ y
    E = solve_triangular(LB, V_lam, lower=True)                             # LB⁻¹ V Λ⁻¹
    g = 1.0 / lam - np.einsum("mn,mn->n", E, E) - beta**2                    # diag G
    h = np.full(n, -0.5 / sn2) if vfe else -0.5 * g
    # with P = L⁻ᵀ V: P C⁻¹ = L⁻ᵀ B⁻¹ V Λ⁻¹ and P C⁻¹ Pᵀ = K_uu⁻¹ − L⁻ᵀ B⁻¹ L⁻¹
    V_beta, V_h = V @ beta, V * h
    R_uf = solve_triangular(L.T, solve_triangular(LB.T, E, lower=False) - np.outer(V_beta, beta)
                            + 2.0 * V_h, lower=False)
    S = eye - cho_solve((LB, True), eye) - np.outer(V_beta, V_beta) + 2.0 * V_h @ V.T
    L_inv = solve_triangular(L, eye, lower=True)
    R_uu = -0.5 * L_inv.T @ S @ L_inv
    dsn2 = 0.5 * g.sum() - (0.5 * (sf2 * n - q.sum()) / sn2**2 if vfe else 0.0)

    W_uf, W_uu = R_uf * Kuf, R_uu * Kuu
    s_uf, s_uu = W_uf.sum(axis=1), W_uu.sum(axis=1)
    WZ, WU = W_uf @ Z, W_uu @ U
    ell2 = ell**2
    d_ell = (s_uf @ U**2 - 2 * np.einsum("md,md->d", U, WZ) + W_uf.sum(axis=0) @ Z**2
             + 2 * (s_uu @ U**2 - np.einsum("md,md->d", U, WU))) / ell2
    d_sf2 = W_uf.sum() + W_uu.sum() - h.sum() * sf2
    dtheta = np.r_[d_sf2, d_ell, dsn2 * sn2]
    dU = (WZ - s_uf[:, None] * U + 2 * (WU - s_uu[:, None] * U)) / ell2
    return float(F), dtheta, dU


def maximise_evidence(theta: np.ndarray, U: np.ndarray, Z: np.ndarray, Y: np.ndarray,
                      bounds: np.ndarray, method: str = "fitc", n_iter: int = 100,
                      inducing_iter: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimise F over all training data with L-BFGS-B and the exact gradients above.

    First each output's θ alone (``n_iter`` iterations, U fixed), then, if
    ``inducing_iter > 0``, all θ jointly with the shared inducing points U (the sum of
    the three objectives). Objectives are divided by n so the tolerances do not depend
    on the data size.

    Parameters
    ----------
    theta : ndarray (3, 7)
        Initial ``[log σ²_f, log ℓ, log σ²_n]`` per output.
    U : ndarray (M, 5)
        Initial inducing points (standardised).
    Z, Y : ndarray (n, 5), (n, 3)
        Standardised training data.
    bounds : ndarray (7, 2)
        Lower/upper bounds of θ (log units).
    method : {"fitc", "dtc"}
        Objective (FITC evidence, or VFE bound for DTC).
    n_iter, inducing_iter : int
        Iteration limits of the two stages.

    Returns
    -------
    theta : ndarray (3, 7)
    U : ndarray (M, 5)
    F : ndarray (3,)
        Final negative log evidence per output (nats).
    """
    from scipy.optimize import minimize

    n, M = len(Z), len(U)
    theta = np.clip(np.array(theta, float), bounds[:, 0], bounds[:, 1])
    if n_iter > 0:
        for j in range(len(theta)):
            def f(th, j=j):
                F, dth, _ = neg_log_evidence(th, U, Z, Y[:, j], method)
                return F / n, dth / n
            theta[j] = minimize(f, theta[j], jac=True, method="L-BFGS-B", bounds=bounds,
                                options={"maxiter": n_iter}).x
    if inducing_iter > 0:
        nth = theta.size

        def f_joint(p):
            th, Up = p[:nth].reshape(theta.shape), p[nth:].reshape(M, -1)
            parts = [neg_log_evidence(th[j], Up, Z, Y[:, j], method) for j in range(len(th))]
            dU = sum(part[2] for part in parts)
            return (sum(part[0] for part in parts) / n,
                    np.r_[np.ravel([part[1] for part in parts]), dU.ravel()] / n)
        box = [tuple(b) for b in np.tile(bounds, (len(theta), 1))] + [(None, None)] * U.size
        p = minimize(f_joint, np.r_[theta.ravel(), U.ravel()], jac=True, method="L-BFGS-B",
                     bounds=box, options={"maxiter": inducing_iter}).x
        theta, U = p[:nth].reshape(theta.shape), p[nth:].reshape(M, -1)
    F = np.array([neg_log_evidence(theta[j], U, Z, Y[:, j], method)[0] for j in range(len(theta))])
    return theta, U, F
