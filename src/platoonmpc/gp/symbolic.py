"""CasADi expressions of a fitted :class:`~platoonmpc.gp.sparse.SparseGP` posterior.

For output j with standardised input z_s = (z − z_mean)/z_scale, inducing points u_m and
kernel vector k_j(z) = [k_j(z_s, u_m)]_m (SE-ARD, eq. of :mod:`platoonmpc.gp.sparse`):

* mean (eq. 5): μ_j(z) = y_mean,j + y_scale,j k_jᵀ α_j;
* Jacobian (J_t of eqs. 6–7), closed form:
  ∂μ_j/∂z = −(y_scale,j / z_scale) ⊙ (z_s Σ_m α_jm k_jm − Uᵀ(α_j ⊙ k_j)) / ℓ²_j;
* latent variance (Σ_d^GP of eq. 8): σ²_j(z) = y²_scale,j (σ²_f,j − k_jᵀ W_j k_j), ≥ 0,
  computed as ‖R_jᵀ k_j‖² with the lower Cholesky factor W_j = R_j R_jᵀ
  (:meth:`SparseGP.variance_factors`): a triangular product of M(M+1)/2 multiply-adds
  per output, half the dense form's, and no M × M intermediate in generated code.

All three take the kernel vectors of :func:`kernel_vectors` so that building them together
evaluates each exponential once.
"""

from __future__ import annotations

import casadi as ca


def kernel_vectors(gp, z) -> list:
    """k_j(z) (M×1 each, j = 0, 1, 2) and the standardised input z_s (d×1)."""
    zs = (z - ca.DM(gp.z_mean_)) / ca.DM(gp.z_scale_)
    U = ca.DM(gp.inducing_)
    M = U.shape[0]
    kvec = []
    for j in range(len(gp.signal_var_)):
        d = (ca.repmat(zs.T, M, 1) - U) / ca.repmat(ca.DM(gp.lengthscales_[j]).T, M, 1)
        kvec.append(gp.signal_var_[j] * ca.exp(-0.5 * ca.sum2(d * d)))
    return kvec, zs


def mean_expr(gp, z, kvec=None):
    """μ_GP(z) (3×1) of eq. (5); ``kvec`` from :func:`kernel_vectors` to share them."""
    kvec = kvec or kernel_vectors(gp, z)[0]
    return ca.vertcat(*(gp.y_mean_[j] + gp.y_scale_[j] * ca.dot(k, ca.DM(gp.alpha_[j]))
                        for j, k in enumerate(kvec)))


def jacobian_expr(gp, z, kvec=None, zs=None):
    """J = ∂μ_GP/∂z (3×d) in closed form (J_t of eqs. 6–7)."""
    if kvec is None:
        kvec, zs = kernel_vectors(gp, z)
    U = ca.DM(gp.inducing_)
    rows = []
    for j, k in enumerate(kvec):
        ak = k * ca.DM(gp.alpha_[j])
        grad = (zs * ca.sum1(ak) - U.T @ ak) / ca.DM(gp.lengthscales_[j] ** 2)
        rows.append((-gp.y_scale_[j] * grad / ca.DM(gp.z_scale_)).T)
    return ca.vertcat(*rows)


def var_expr(gp, z, kvec=None):
    """Latent variance diag Σ_d^GP(z) (3×1) of eq. (8) through the factors R_jᵀ k_j."""
    kvec = kvec or kernel_vectors(gp, z)[0]
    rows = []
    for j, (k, Rt) in enumerate(zip(kvec, gp.variance_factors())):
        kt = ca.mtimes(ca.sparsify(ca.DM(Rt)), k)           # upper triangular R_jᵀ
        rows.append(gp.y_scale_[j] ** 2 * ca.fmax(gp.signal_var_[j] - ca.sumsqr(kt), 0.0))
    return ca.vertcat(*rows)

