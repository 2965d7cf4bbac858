"""Rauch–Tung–Striebel smoother (paper Eq. 4) in error-state form over the forward history.

The forward filter is closed loop: after each epoch's updates the error state is zero and the nominal state
carries the estimate. Let e_s(k) be the smoothed error relative to the *post-update* nominal at epoch k and
Δx(k) the correction the filter applied at epoch k (post-update nominal = predicted nominal ⊕ Δx(k)). The
smoothed error relative to the *predicted* nominal at k+1 is then e_s(k+1) + Δx(k+1), and since the
predicted error mean is Φ·0 = 0, Eq. 4 becomes

    J_k = P⁺_k Φ_{k+1}ᵀ (P⁻_{k+1})⁻¹,   e_s(k) = J_k (e_s(k+1) + Δx(k+1)),   P_s(k) = P⁺_k + J_k (P_s(k+1) − P⁻_{k+1}) J_kᵀ

with e_s(last) = 0, P_s(last) = P⁺(last). The gains are computed for all epochs in one batched solve;
only the two short recursions run in a Python loop. Between epochs the nominal state is the uncorrected
strapdown, along which the error evolves smoothly: the smoothed error and covariance at the IMU samples
between two epochs are interpolated linearly in time between e_s(k) and e_s(k+1) + Δx(k+1).
"""
from __future__ import annotations

import numpy as np

from .filter import ForwardHistory


def rts(h: ForwardHistory, progress=None) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed errors (E, n) relative to the post-update nominal at each epoch, and covariances (E, n, n)."""
    E, n = h.dx.shape
    e_s = np.zeros((E, n))
    P_s = np.empty_like(h.P_plus)
    P_s[-1] = h.P_plus[-1]
    if E == 1:
        return e_s, P_s
    # J_kᵀ = (P⁻_{k+1})⁻¹ Φ_{k+1} P⁺_k, batched; chunks bound the temporary memory on long runs
    J = np.empty((E - 1, n, n))
    chunk = 4096
    for a in range(0, E - 1, chunk):
        b = min(E - 1, a + chunk)
        J[a:b] = np.swapaxes(np.linalg.solve(h.P_minus[a + 1:b + 1], h.Phi[a + 1:b + 1] @ h.P_plus[a:b]), 1, 2)
    step = max(1, (E - 1) // 50)
    for k in range(E - 2, -1, -1):
        Jk = J[k]
        e_s[k] = Jk @ (e_s[k + 1] + h.dx[k + 1])
        Pk = h.P_plus[k] + Jk @ (P_s[k + 1] - h.P_minus[k + 1]) @ Jk.T
        P_s[k] = 0.5 * (Pk + Pk.T)
        if progress is not None and k % step == 0:
            progress("smoother", float(E - 1 - k), float(E - 1))
    return e_s, P_s
