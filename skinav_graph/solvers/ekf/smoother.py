"""Rauch–Tung–Striebel smoother (paper Eq. 4) in error-state form over the forward history.

The forward filter is closed loop: after each epoch's updates the error state is zero and the nominal state
carries the estimate. Let e_s(k) be the smoothed error relative to the *post-update* nominal at epoch k and
Δx(k) the correction the filter applied at epoch k (post-update nominal = predicted nominal ⊕ Δx(k)). The
smoothed error relative to the *predicted* nominal at k+1 is then e_s(k+1) + Δx(k+1), and since the
predicted error mean is Φ·0 = 0, Eq. 4 becomes

    J_k = P⁺_k Φ_{k+1}ᵀ (P⁻_{k+1})⁻¹,   e_s(k) = J_k (e_s(k+1) + Δx(k+1)),   P_s(k) = P⁺_k + J_k (P_s(k+1) − P⁻_{k+1}) J_kᵀ

with e_s(last) = 0, P_s(last) = P⁺(last). The gains are computed in batched solves over chunks of epochs
(from the end backwards); only the two short recursions run in a Python loop. Between epochs the nominal
state is the uncorrected strapdown, along which the error evolves smoothly: the smoothed error and covariance
at the IMU samples between two epochs are interpolated linearly in time between e_s(k) and
e_s(k+1) + Δx(k+1) (see :func:`skinav_graph.solvers.ekf.solver.solve`).
"""
from __future__ import annotations

import numpy as np

from .filter import ForwardHistory

CHUNK = 2048          # epochs per batched gain computation (bounds the temporary memory on long runs)


def rts(h: ForwardHistory, progress=None, in_place: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed errors (E, n) relative to the post-update nominal at each epoch, and covariances (E, n, n).

    ``in_place`` writes the smoothed covariances over ``h.P_plus`` (saves E·n² floats on long runs)."""
    E, n = h.dx.shape
    e_s = np.zeros((E, n))
    P_s = h.P_plus if in_place else h.P_plus.copy()
    if E == 1:
        return e_s, P_s
    step = max(1, (E - 1) // 50)
    for a in range(((E - 2) // CHUNK) * CHUNK, -1, -CHUNK):
        b = min(E - 1, a + CHUNK)
        # J_kᵀ = (P⁻_{k+1})⁻¹ Φ_{k+1} P⁺_k for k in [a, b), batched (P⁺_k is still the filter's here)
        J = np.swapaxes(np.linalg.solve(h.P_minus[a + 1:b + 1], h.Phi[a + 1:b + 1] @ P_s[a:b]), 1, 2)
        for k in range(b - 1, a - 1, -1):
            Jk = J[k - a]
            e_s[k] = Jk @ (e_s[k + 1] + h.dx[k + 1])
            Pk = P_s[k] + Jk @ (P_s[k + 1] - h.P_minus[k + 1]) @ Jk.T
            P_s[k] = 0.5 * (Pk + Pk.T)
            if progress is not None and k % step == 0:
                progress("smoother", float(E - 1 - k), float(E - 1))
    return e_s, P_s
