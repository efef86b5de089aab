"""The offline mode of :class:`~tiltfusion.estimators.tilt3d.Tilt3D`: a Rauch-Tung-Striebel
pass backwards over the error state of a recorded forward run.

For each step k (from the end), with the forward posterior x_k, P_k, the prior of the
next step x-_{k+1}, P-_{k+1} and its transition F_{k+1}:

    C_k    = P_k F' (P-_{k+1})^-1
    d_k    = C_k (xs_{k+1} [-] x-_{k+1})          the error-state difference:
                                                   tilt: rotation (earth x, y) taking the
                                                   prior attitude to the smoothed one
    xs_k   = x_k [+] d_k                           q <- exp(d_tilt/2) (x) q, b += d_b, v += d_v
    Ps_k   = P_k + C_k (Ps_{k+1} - P-_{k+1}) C_k'

Rows before (and at) the first tilt have no transition and keep the forward values.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from typing import TYPE_CHECKING

from ..geometry import quat_mul_terms, quat_up
from .tilt3d_state import _PAIRS, N_ERR
from .tilt3d_compiled import compiled

transition_matrix = compiled("transition_matrix")  # the step's F (tilt3d_step.f_times)
_quat_mul = numba.njit(cache=True, inline="always")(quat_mul_terms)  # geometry's product, in the loop

if TYPE_CHECKING:
    from .tilt3d import TiltEstimates

_R2D = 180.0 / math.pi


# at module level (this module is imported only by Tilt3D.smooth), so that numba's disk
# cache holds: a closure over another compiled function would be compiled afresh each time
@numba.njit(cache=True)
def _unpack(row, out):
    k = 0
    for i in range(N_ERR):
        for j in range(i, N_ERR):
            out[i, j] = row[k]
            out[j, i] = row[k]
            k += 1


@numba.njit(cache=True)
def _backward(quat, bias_dps, cov, rec_qp, rec_vp, rec_pp, rec_f, rec_v):
    n = quat.shape[0]
    Pk = np.empty((N_ERR, N_ERR))
    Pp = np.empty((N_ERR, N_ERR))
    Ps = np.empty((N_ERR, N_ERR))
    F = np.zeros((N_ERR, N_ERR))
    D = np.empty(N_ERR)
    if n == 0:
        return
    _unpack(cov[n - 1], Ps)
    vs0, vs1 = rec_v[n - 1, 0], rec_v[n - 1, 1]
    for k in range(n - 2, -1, -1):
        f = rec_f[k + 1]
        if f[0] != f[0]:  # step k+1 did not predict: the forward values stand from here on
            break
        _unpack(cov[k], Pk)
        _unpack(rec_pp[k + 1], Pp)
        transition_matrix(f, F)  # the step's F (tilt3d_step: its structure written once)
        # C' = Pp^-1 (F Pk), Pp and Pk symmetric
        Ct = np.linalg.solve(Pp, F @ Pk)
        C = Ct.T.copy()
        # the tilt part of xs_{k+1} [-] x-_{k+1}: e = qs (x) conj(qp), its rotation vector
        ew, ex, ey, ez = _quat_mul(quat[k + 1, 0], quat[k + 1, 1], quat[k + 1, 2], quat[k + 1, 3],
                                   rec_qp[k + 1, 0], -rec_qp[k + 1, 1], -rec_qp[k + 1, 2], -rec_qp[k + 1, 3])
        if ew < 0.0:
            ew, ex, ey, ez = -ew, -ex, -ey, -ez
        sn = math.sqrt(ex * ex + ey * ey + ez * ez)
        g = 2.0 * math.atan2(sn, ew) / sn if sn > 1e-15 else 2.0
        D[0], D[1] = ex * g, ey * g
        for j in range(3):  # the prior bias of step k+1 is the posterior of step k
            D[2 + j] = (bias_dps[k + 1, j] - bias_dps[k, j]) / _R2D
        D[5], D[6] = vs0 - rec_vp[k + 1, 0], vs1 - rec_vp[k + 1, 1]
        d = C @ D
        # xs_k = x_k [+] d
        th2 = d[0] * d[0] + d[1] * d[1]
        th = math.sqrt(th2)
        c = math.cos(0.5 * th)
        s = math.sin(0.5 * th) / th if th > 1e-12 else 0.5 - th2 / 48.0
        nw, nx, ny, nz = _quat_mul(c, s * d[0], s * d[1], 0.0, quat[k, 0], quat[k, 1], quat[k, 2], quat[k, 3])
        s = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        quat[k, 0], quat[k, 1], quat[k, 2], quat[k, 3] = nw * s, nx * s, ny * s, nz * s
        for j in range(3):
            bias_dps[k, j] += d[2 + j] * _R2D
        vs0, vs1 = rec_v[k, 0] + d[5], rec_v[k, 1] + d[6]
        Ps = Pk + C @ (Ps - Pp) @ C.T
        m = 0
        for i in range(N_ERR):
            for j in range(i, N_ERR):
                cov[k, m] = 0.5 * (Ps[i, j] + Ps[j, i])
                m += 1



def tilt3d_rts_backward(est: TiltEstimates, rec_qp, rec_vp, rec_pp, rec_f, rec_v, rec_po) -> None:
    """Turn a recorded forward run (``est`` and the records of the recording kernel) into
    the smoothed one, in place; ``rec_po`` (the posterior covariance) becomes the smoothed one."""
    _backward(est.quat, est.bias, rec_po, rec_qp, rec_vp, rec_pp, rec_f, rec_v)
    est.cov_full = rec_po
    est.tilt_cov_rad2[:] = rec_po[:, [_PAIRS.index(p) for p in ((0, 0), (0, 1), (1, 1))]]
    est.bias_var_rad2[:] = rec_po[:, [_PAIRS.index((k, k)) for k in (2, 3, 4)]]
    up = quat_up(est.quat)
    up[~np.isfinite(est.up[:, 0])] = np.nan
    est.up[:] = up
    est._pitch_roll = None
