"""The tracker's linear algebra: Jacobians of the env's one-step map and finite-horizon LQR.

:func:`linearise` differentiates the RK4 step of eq. (1) over one control period
(:func:`planners.kinematics.rk4_step`) along a reference; :func:`lqr_gains` runs the backward
Riccati recursion over those Jacobians for the time-varying gains of ``u = u_ff - K e``.
"""

from __future__ import annotations

import numpy as np

from planners.kinematics import rk4_step

__all__ = ["linearise", "lqr_gains"]


def linearise(
    states: np.ndarray, controls: np.ndarray, dt: float, wheelbase: float, h: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of the one-step RK4 map ``s+ = F(s, u)`` over ``dt`` s at each (s_k, u_k).

    ``states`` (M, 5), ``controls`` (M, 2). Central differences of
    :func:`planners.kinematics.rk4_step` in one batched call. Returns A (M, 5, 5), B (M, 5, 2).
    """
    s = np.asarray(states, float)
    u = np.asarray(controls, float)
    m = s.shape[0]
    eye = np.eye(7) * h
    # 14 perturbed copies of every (s, u): + and - along each of the 7 inputs
    su = np.concatenate([s, u], axis=1)  # (M, 7)
    pert = np.concatenate([su[:, None, :] + eye[None], su[:, None, :] - eye[None]], axis=1)
    pert = pert.reshape(-1, 7)
    out = rk4_step(pert[:, :5], pert[:, 5:], dt, wheelbase).reshape(m, 2, 7, 5)
    jac = (out[:, 0] - out[:, 1]) / (2.0 * h)  # (M, 7 inputs, 5 outputs)
    jac = np.transpose(jac, (0, 2, 1))  # (M, 5, 7)
    return jac[:, :, :5], jac[:, :, 5:]


def lqr_gains(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    Qf: np.ndarray,
    return_cost: bool = False,
):
    """Finite-horizon discrete LQR: gains K (M, m, n) of ``u_k = -K_k e_k``.

    Minimises ``sum_k (e_k' Q e_k + du_k' R du_k) + e_M' Qf e_M`` subject to
    ``e_{k+1} = A_k e_k + B_k du_k`` by the backward Riccati recursion
    ``K_k = (R + B'PB)^-1 B'PA``, ``P <- Q + A'P(A - B K_k)``. With ``return_cost`` also the
    cost-to-go matrices P (M+1, n, n) (``P_M = Qf``).
    """
    m = A.shape[0]
    nu = B.shape[2]
    K = np.empty((m, nu, A.shape[1]))
    P = np.array(Qf, float)
    costs = np.empty((m + 1, *P.shape)) if return_cost else None
    if return_cost:
        costs[m] = P
    at = np.transpose(A, (0, 2, 1))
    bt = np.transpose(B, (0, 2, 1))
    for k in range(m - 1, -1, -1):
        btp = bt[k] @ P
        s = R + btp @ B[k]
        if nu == 2:  # the common case, without LAPACK's per-call overhead
            det = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
            inv = np.array([[s[1, 1], -s[0, 1]], [-s[1, 0], s[0, 0]]]) / det
            gain = inv @ (btp @ A[k])
        else:
            gain = np.linalg.solve(s, btp @ A[k])
        K[k] = gain
        P = Q + at[k] @ (P @ (A[k] - B[k] @ gain))
        P = 0.5 * (P + P.T)
        if return_cost:
            costs[k] = P
    return (K, costs) if return_cost else K
