"""Numba kernel of :func:`uns_pose.align.ransac.score_hypotheses` on the CPU, imported on first
use (module level, so numba's disk cache holds it across processes).

The re-score is two gathers and three weighted sums per hypothesis; as torch ops each is a pass
over (H, Vs + Vr) arrays with its temporaries (1.3-2.0 ms for 1024 hypotheses of a car pair at
one thread), in one loop per hypothesis it is one pass (0.5-0.9 ms), with the sums in float64.
"""

import numpy as np
from numba import njit, prange


@njit(parallel=True, fastmath=True, cache=True)
def weighted_losses(u_s, u_r, nn_s, d_s, nn_r, d_r, app_s, app_r, a_s, a_r, alpha):  # pragma: no cover - compiled
    """(H,) float32: ((1 - alpha) sum w d_geo + alpha sum a d_app) / (sum w + sum a) with the
    geometric weights w = u_s[i] u_r[nn_s[h, i]] and u_r[j] u_s[nn_r[h, j]].

    u_s (Vs,), u_r (Vr,): per-vertex weight factors; nn_s, d_s, app_s (H, Vs) and nn_r, d_r,
    app_r (H, Vr): neighbours, their distances and the appearance distances; a_s (Vs,),
    a_r (Vr,): the appearance weights (the same for every hypothesis)."""
    H, Vs, Vr = nn_s.shape[0], nn_s.shape[1], nn_r.shape[1]
    appearance_total = 0.0
    for i in range(Vs):
        appearance_total += a_s[i]
    for j in range(Vr):
        appearance_total += a_r[j]
    out = np.empty(H, np.float32)
    for h in prange(H):
        geo, total, app = 0.0, 0.0, 0.0
        for i in range(Vs):
            w = u_s[i] * u_r[nn_s[h, i]]
            geo += w * d_s[h, i]
            total += w
            app += a_s[i] * app_s[h, i]
        for j in range(Vr):
            w = u_r[j] * u_s[nn_r[h, j]]
            geo += w * d_r[h, j]
            total += w
            app += a_r[j] * app_r[h, j]
        out[h] = ((1.0 - alpha) * geo + alpha * app) / (total + appearance_total)
    return out
