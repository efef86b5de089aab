"""The 3-D tilt filter's state and constants: the layout of the arrays its step works on
(:mod:`.tilt3d_step`), shared by the filter (:mod:`.tilt3d`), its smoother
(:mod:`.tilt3d_smoother`), the reference and the C export, so that none imports another at
load time (and none needs numba for it).

* ``x``, the state: quaternion ``qw qx qy qz`` (sensor to earth), gyro bias ``b`` [rad/s],
  the high-passed horizontal velocity ``v`` [m/s], the error covariance ``P`` (7 x 7, both
  halves kept equal), the rest detector's low-passes ``lg`` (gyro, rad/s), ``la``
  (accelerometer) and ``ra`` (the accelerometer's low-pass when the rest window began), the
  rest time, the variance of the errors not estimated ``vs`` (the gyro scale's and ``vk``, the shocks'), the ready flag, the last accelerometer
  reading ``ap`` and the gyro's then ``gp`` (the shock model's) and ``hs`` (for each sensor axis, the earth x, y
  components of the angle it turned, as the filter has not yet corrected it: the gyro-scale
  term's).
* ``k``, the constants of :meth:`~tiltfusion.estimators.tilt3d.Tilt3DParams.constants`.
* ``w``, scratch: ``A`` (F P), the gains, the error-state estimate ``d``, the transition's
  terms ``f`` (what a record keeps for the smoother) and the gyro reading in rad/s.

The three live in one float64 buffer, one after the other (the slot constants below are
indices into it), so that a call passes one array and makes no views: the step functions
take ``x``, ``k`` and ``w`` apart for the reader, and are given the same buffer three times.
"""

import math

N_ERR = 7  # error state: dtheta_x, dtheta_y [rad], db_x, db_y, db_z [rad/s], dv_x, dv_y [m/s]
PAIRS = tuple((i, j) for i in range(N_ERR) for j in range(i, N_ERR))  # the 28 stored covariance entries
_PAIRS = list(PAIRS)  # the name the smoother imports

# -- the state vector x
QW, QX, QY, QZ, BX, BY, BZ, VX, VY = range(9)
P0 = 9                          # x[P0 + 7 i + j] = P[i, j]
LG = P0 + N_ERR * N_ERR         # the gyro's low-pass (3)
LA = LG + 3                     # the accelerometer's low-pass (3)
RA = LA + 3                     # the accelerometer's low-pass when the rest window began (3)
REST_S, VS, READY = RA + 3, RA + 4, RA + 5
AP = READY + 1                  # the last valid accelerometer reading (3)
HS = AP + 3                     # x[HS + 2 a + c]: sensor axis a's turned angle, earth component c (6)
GP = HS + 6                     # the gyro reading of that sample [rad/s] (3)
VK = GP + 3                     # the shocks' tilt variance (reported, not in the gain) [rad^2]
N_STATE = VK + 1
#: the names of the state's slots (the C export's struct fields; P's lower half names the upper one)
STATE_NAMES = (("qw", "qx", "qy", "qz", "bx", "by", "bz", "vx", "vy")
               + tuple(f"p{min(i, j)}{max(i, j)}" for i in range(N_ERR) for j in range(N_ERR))
               + ("lgx", "lgy", "lgz", "lax", "lay", "laz", "rax", "ray", "raz", "rest_s", "vs", "ready",
                  "apx", "apy", "apz", "hsxx", "hsxy", "hsyx", "hsyy", "hszx", "hszy", "gpx", "gpy", "gpz", "vk"))

# -- the constants k, in the order of Tilt3DParams.constants() (densities in rad, s, m)
CONSTS = ("q_gyro", "q_bias", "q_vel", "r_acc", "k_mag", "gate_acc", "r_vel", "use_vel", "inv_tau_v",
          "gate_vel", "g0", "use_rest", "rest_g2", "rest_a2", "rest_time", "rest_tau", "p0_tilt", "p0_bias",
          "rest_rate", "bias_max", "rest_tilt2", "q_scale", "tilt_floor", "shock")
N_CONST = len(CONSTS)
K0 = N_STATE                    # the constants follow the state in one buffer: k[Q_GYRO] = buf[K0]
(Q_GYRO, Q_BIAS, Q_VEL, R_ACC, K_MAG, GATE_ACC, R_VEL, USE_VEL, INV_TAU_V, GATE_VEL, G0, USE_REST, REST_G2,
 REST_A2, REST_TIME, REST_TAU, P0_TILT, P0_BIAS, REST_RATE, BIAS_MAX, REST_TILT2, Q_SCALE,
 TILT_FLOOR, SHOCK) = range(K0, K0 + N_CONST)

# -- the scratch w, after the constants
WA = K0 + N_CONST               # A = F P (7 x 7)
WK = WA + N_ERR * N_ERR         # the accelerometer's gain K (7 x 2)
WM = WK + 2 * N_ERR             # K S (7 x 2)
WD = WM + 2 * N_ERR             # the error-state estimate d (7)
WKV = WD + N_ERR                # a scalar measurement's gain (7)
WF = WKV + N_ERR                # the transition terms f (N_F)
WG = WF + 8                     # the gyro reading [rad/s] (3)
WY = WG + 3                     # a column of F P F' (7)
WSAVE = WY + N_ERR              # the state before the step (the guard's)
N_BUF = WSAVE + N_STATE
#: the transition's terms, in the order of :func:`.tilt3d_step.transition` (what a record keeps for the smoother)
F_NAMES = ("f02", "f03", "f04", "f12", "f13", "f14", "phi", "f51")
N_F = len(F_NAMES)
#: the name of each slot of the buffer (state, constants, scratch) in the C export, where the
#: state is a struct, the constants another and the scratch locals (P's lower half names the upper one)
BUF_NAMES = (STATE_NAMES + CONSTS
             + tuple(f"a{i}{j}" for i in range(N_ERR) for j in range(N_ERR))
             + tuple(f"k{i}{c}" for i in range(N_ERR) for c in range(2))
             + tuple(f"m{i}{c}" for i in range(N_ERR) for c in range(2))
             + tuple(f"d{i}" for i in range(N_ERR)) + tuple(f"k{i}" for i in range(N_ERR)) + F_NAMES
             + ("gxr", "gyr", "gzr") + tuple(f"y{i}" for i in range(N_ERR))
             + tuple(f"save_{n}" for n in STATE_NAMES))
assert len(BUF_NAMES) == N_BUF

NAN = math.nan
INF = math.inf
D2R = math.pi / 180.0
R2D = 180.0 / math.pi
LOG_2PI = math.log(2.0 * math.pi)
P0_VEL = 0.01  # initial velocity variance [(m/s)^2]: the body may be moving at the first sample


