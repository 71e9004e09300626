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

**Batched form (the controller's GP layer).** Over N points the same quantities are two
BLAS products and one vectorised exponential (:func:`kernel_exponents`,
:func:`product_factors`) followed by a few scalar operations per point
(:func:`posterior_from_products`). With w_ji = 1/(z_scale,i ℓ_ji)² and the inducing points
in z units c_m = z_mean + z_scale ⊙ u_m, expanding around z_mean,

    log k_jm(z) = log σ²_f,j − ½ Σ_i w_ji (z_i − c_mi)²  =  log c_j(z) + [z, 1] g_jm,
    log c_j(z) = −½ Σ_i w_ji (z_i − z_mean,i)²,
    g_jm = [u_m / (z_scale ℓ²_j);  log σ²_f,j − Σ_i u_mi z_mean,i / (z_scale,i ℓ²_ji) − ½ Σ_i u²_mi / ℓ²_ji]

(:func:`log_scale`): the 3 M scaled kernels k̃_jm = k_jm / c_j(z) of a point are the
exponentials of one row of a matrix product, and c_j(z) ≤ 1 is a factor per point and
output. log k̃_jm ≤ log σ²_f,j + ‖z_s/ℓ_j‖ ‖u_m/ℓ_j‖ (Cauchy–Schwarz), so k̃ overflows only
for a regressor several hundred lengthscales away from the data mean (the shipped model:
≈ 260), far outside any state the vehicle model describes. Then ṽ_j = k̃_jᵀ [R_j | α_j | α_j ⊙ U] gives ‖R_jᵀ k_j‖² = c_j² ‖ṽ_j,1:M‖²,
s_j = k_jᵀ α_j = c_j ṽ_j,M+1 and t_j = Uᵀ(α_j ⊙ k_j) = c_j ṽ_j,M+2:, from which

    μ_j = y_mean,j + y_scale,j s_j,   ∂μ_j/∂z = −(y_scale,j / z_scale) ⊙ (z_s s_j − t_j) / ℓ²_j,
    σ²_j = y²_scale,j max(σ²_f,j − ‖R_jᵀ k_j‖², 0).
"""

from __future__ import annotations

import casadi as ca
import numpy as np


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



def kernel_exponents(gp) -> np.ndarray:
    """G ((d + 1) × (n_out M)): log k̃_jm(z) = [z, 1] G[:, j M + m] (module notes)."""
    U, ls = np.asarray(gp.inducing_, float), np.asarray(gp.lengthscales_, float)
    M, n_out = U.shape[0], ls.shape[0]
    G = np.zeros((U.shape[1] + 1, n_out * M))
    for j in range(n_out):
        a = U / (gp.z_scale_ * ls[j] ** 2)                      # (M, d): w_j (c_m − z_mean)
        G[:-1, j * M:(j + 1) * M] = a.T
        G[-1, j * M:(j + 1) * M] = (np.log(gp.signal_var_[j]) - a @ gp.z_mean_
                                    - 0.5 * ((U / ls[j]) ** 2).sum(axis=1))
    return G


def log_scale(gp, z):
    """log c_j(z) = −½ Σ_i w_ji (z_i − z_mean,i)² (n_out × 1, SX) of :func:`kernel_exponents`."""
    zs = (z - ca.DM(gp.z_mean_)) / ca.DM(gp.z_scale_)
    return ca.vertcat(*(-0.5 * ca.sumsqr(zs / ca.DM(ls)) for ls in gp.lengthscales_))


def product_factors(gp) -> np.ndarray:
    """C (n_out, M, M + 1 + d): C_j = [R_j | α_j | α_j ⊙ U] (R_j lower, W_j = R_j R_jᵀ)."""
    R = np.array([Rt.T for Rt in gp.variance_factors()])
    a = np.asarray(gp.alpha_, float)[:, :, None]
    return np.concatenate([R, a, a * gp.inducing_[None]], axis=2)


def posterior_from_products(gp, z, s, t, q=None):
    """μ (n_out×1), J = ∂μ/∂z (n_out×d) and, given q_j = ‖R_jᵀ k_j‖², the latent variance.

    ``s`` (n_out), ``t`` (n_out × d) and ``q`` (n_out) are the entries of v_j of the
    module notes ("batched form"), as SX; returns ``(mu, J, var)`` (``var`` None without q).
    """
    zs = (z - ca.DM(gp.z_mean_)) / ca.DM(gp.z_scale_)
    mu, rows, var = [], [], []
    for j in range(len(gp.signal_var_)):
        mu.append(gp.y_mean_[j] + gp.y_scale_[j] * s[j])
        coef = -gp.y_scale_[j] / (gp.z_scale_ * gp.lengthscales_[j] ** 2)
        rows.append((ca.DM(coef) * (zs * s[j] - t[j, :].T)).T)
        if q is not None:
            var.append(gp.y_scale_[j] ** 2 * ca.fmax(gp.signal_var_[j] - q[j], 0.0))
    return ca.vertcat(*mu), ca.vertcat(*rows), (ca.vertcat(*var) if q is not None else None)
