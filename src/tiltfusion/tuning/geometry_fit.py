"""The robot's geometry from its own log: the accelerometer's height above the axle and the
encoders' scale, for model-aided tilt (``tiltfusion tune ROBOTLOG``).

The accelerometer along the body's forward axis reads (:mod:`tiltfusion.estimators.model_aided`)

    ax = s a_enc cos(theta) + h theta'' - d theta'^2 - g sin(theta)

with a_enc the axle's acceleration the encoders give at scale 1. Both s and h enter
linearly: one regression finds them together, from the accelerometer itself (the robot's
dynamics model is not needed, nor trusted: a scale taken from it inherits what the model
lacks, the motor's step-held voltage and its back-EMF within a step, and took h 3-7 % low
with it on pushes). The log is low-passed by one Gaussian filter K, applied to every side:
a derivative is never estimated on its own but taken as the filter's (K' * x is the
filtered x'), so the filter's lag and attenuation cancel, and products like a cos(theta)
are written as derivatives of what the log measures (a cos(theta) = (v cos(theta))' +
v theta' sin(theta)). The tilt and its rate come from the model-aided filter run with the
current guess, a few times.

Honest standard errors: the residuals of a smoothed regression are correlated over the
filter's span and over the modelling errors' (pushes, the motor's steps): the coefficients'
covariance is a Newey-West (HAC) one over those lags, and a moving-block bootstrap of the
rows' score contributions checks it; the larger is kept. What the fit at twice the window
differs by is modelling error the residuals cannot show: it is added. The scale's fit
subtracts the encoder counts' known noise from its normal equations (errors in variables,
:func:`_solve`) and both fits take their tilt from the gyro's integral held to the
accelerometer's tilt (:func:`_gyro_tilt`, :func:`_acc_tilt`): each had taken the scale
0.2-1.6 % off, and the filter's tilt had h refused at 1000 Hz. A gyro's scale error passes
into both: their σ carry what a stated one moves them by. Coverage over seeds,
heights and rates is tested (tests/test_geometry_fit.py; ``python
benchmarks/bench_identify_height.py``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from tiltfusion.errors import ParameterError, setting
from tiltfusion.estimators.model_aided import ModelAidedParams, ModelAidedTilt

__all__ = ["GeometryFit", "RobotDynamics", "identify_geometry", "check_gyro_scale_std"]


@dataclass(frozen=True)
class RobotDynamics:
    """The two-wheeled robot's pitch-plane equations of motion, whose sum the motor torque
    cancels from: (m11 + m12) phi'' + (m12 + m22) theta'' = mlr theta'^2 sin(theta) +
    mgl sin(theta) - rolling friction, with m12 = mlr cos(theta) - two_nJ and a = r phi''
    (:class:`tiltfusion.sim.robot.model.RobotModel` has them). Units: kg m^2 (m11, m22,
    two_nJ, mlr), N m (mgl), m (r)."""

    m11: float
    m22: float
    mlr: float
    two_nJ: float
    mgl: float
    r: float


@dataclass(frozen=True)
class GeometryFit:
    """What :func:`identify_geometry` found: the sensor height [m] and the encoders' scale,
    their standard errors, the RMS of the regression's residual as a tilt [deg], how many
    samples it used and how many times the filter was run."""

    height_m: float
    height_std_m: float
    encoder_scale: float
    encoder_scale_std: float
    residual_deg: float
    samples: int
    iterations: int

    def to_dict(self) -> dict:
        return asdict(self)


def _gauss_kernels(dt: float, sigma_s: float):
    """One Gaussian low-pass K of std sigma_s [s] and its first two derivatives, as
    convolution taps (times dt): K' * x is the smoothed x' and K'' * x the smoothed x''."""
    m = int(math.ceil(5.0 * sigma_s / dt))
    tau = np.arange(-m, m + 1) * dt
    k = np.exp(-0.5 * (tau / sigma_s) ** 2) / (sigma_s * math.sqrt(2.0 * math.pi)) * dt
    k = k / k.sum()
    # the truncated tails would leave K'' a small sum, which times a travel of metres is
    # an offset: make the moments exact (K'' kills constants and ramps, K' constants)
    k1 = -tau / sigma_s ** 2 * k
    k1 = k1 / -(k1 @ tau)
    k2 = (tau ** 2 / sigma_s ** 4 - 1.0 / sigma_s ** 2) * k
    k2 = k2 - k2.sum() * k
    return k, k1, k2 / (0.5 * k2 @ tau ** 2)


def _hac(A: np.ndarray, res: np.ndarray, lags: int) -> np.ndarray:
    """Newey-West covariance of least-squares coefficients (Bartlett weights up to ``lags``)."""
    x = A * res[:, None]
    s = x.T @ x
    for j in range(1, min(lags, len(res) - 1) + 1):
        g = x[j:].T @ x[:-j]
        s += (1.0 - j / (lags + 1.0)) * (g + g.T)
    inv = np.linalg.pinv(A.T @ A)
    return inv @ s @ inv


def _block_bootstrap(A: np.ndarray, res: np.ndarray, block: int, draws: int = 200, seed: int = 0) -> np.ndarray:
    """Covariance of the coefficients by a moving-block bootstrap of the score sums: the
    coefficient error is (A'A)^-1 sum_k A_k res_k, the sum redrawn in blocks of ``block``
    rows (longer than the residuals' correlation) with replacement."""
    x = A * res[:, None]
    n = len(res)
    block = max(1, min(block, n // 4))
    nb = n // block
    sums = np.add.reduceat(x[: nb * block], np.arange(0, nb * block, block), axis=0)  # disjoint block sums
    # moving blocks: every start, not only the disjoint ones
    c = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    moving = c[block:] - c[:-block]
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(moving), size=(draws, nb))
    tot = moving[picks].sum(axis=1)
    tot -= tot.mean(axis=0)
    inv = np.linalg.pinv(A.T @ A)
    del sums
    return inv @ (tot.T @ tot / (draws - 1)) @ inv


def _solve(A: np.ndarray, y: np.ndarray, m: np.ndarray, noise: np.ndarray | None):
    """Least squares on the rows ``m``; with ``noise`` (n, p, p), each row's regressor-noise
    covariance, the errors-in-variables one: (A'A - sum noise)^-1 A'y, as the noise in A
    adds sum noise to A'A on average and pulls the coefficients toward 0 by as much."""
    if noise is None:
        return np.linalg.lstsq(A[m], y[m], rcond=None)[0]
    return np.linalg.solve(A[m].T @ A[m] - noise[m].sum(axis=0), A[m].T @ y[m])


def _trimmed_lstsq(A: np.ndarray, y: np.ndarray, lags: int, passes: int = 6, k: float = 3.0,
                   noise: np.ndarray | None = None):
    """Least squares that drops rows with residuals beyond k sigma (pushes, bumps: forces
    no model has), a few passes, then corrected for ``noise`` in the regressors (:func:`_solve`);
    returns coefficients, their standard errors (the larger of Newey-West and the block
    bootstrap), the rows used and their residuals."""
    m = np.all(np.isfinite(A), axis=1) & np.isfinite(y)
    for _ in range(passes):
        # the rows are chosen on the plain fit: one that subtracts the noise leans on the
        # rows it keeps, and trimming on its residuals ran away (scale 1.3 on exact encoders)
        coef = _solve(A, y, m, None)
        res = y - A @ coef
        # sigma from the median: pushes fill a quarter of a push log, and an RMS sigma that
        # holds them kept the smaller ones in, which took the scale 2-5 % low
        sigma = 1.4826 * float(np.median(np.abs(res[m])))
        m = m & (np.abs(res) <= k * sigma)
    coef = _solve(A, y, m, noise)
    # the dropped rows are gaps: zero residuals there keep the lag structure of the rest
    res = np.where(m, y - A @ coef, 0.0)
    Am = np.where(m[:, None], A, 0.0)
    dof = m.sum() / max(1, int(m.sum()) - A.shape[1])
    var = np.maximum(np.diag(_hac(Am, res, lags)), np.diag(_block_bootstrap(Am, res, 2 * lags))) * dof
    return coef, np.sqrt(np.maximum(var, 0.0)), m, res[m]


def _encoder_noise(sigma_m: float, dt: float, k0: np.ndarray, k1: np.ndarray, a: np.ndarray,
                   b: np.ndarray) -> np.ndarray:
    """Per row, the covariance (n, 3, 3) that white travel noise of std ``sigma_m`` puts
    into the regressors [K'(a v) + K(b v), K' travel, 1, t] with v the central difference of
    the travel, a and b taken as constant over the filter's span."""
    d = np.array([1.0, 0.0, -1.0]) / (2.0 * dt)
    c1, c0 = np.convolve(k1, d), np.convolve(k0, d)  # the taps from the travel to K'(v), K(v)
    pad = (len(c1) - len(k1)) // 2
    k1p = np.pad(k1, pad)
    s2 = sigma_m ** 2
    out = np.zeros((len(a), 4, 4))
    out[:, 0, 0] = s2 * (a * a * (c1 @ c1) + 2 * a * b * (c1 @ c0) + b * b * (c0 @ c0))
    out[:, 0, 1] = out[:, 1, 0] = s2 * (a * (c1 @ k1p) + b * (c0 @ k1p))
    out[:, 1, 1] = s2 * (k1 @ k1)
    return np.where(np.isfinite(out), out, 0.0)


def _gyro_tilt(t: np.ndarray, gyro_dps: np.ndarray, angle_deg: np.ndarray, anchor_s: float):
    """The tilt and its rate [rad, rad/s] the regressions use: the gyro's integral, held to
    ``angle_deg`` (the accelerometer's tilt, :func:`_acc_tilt`) only by a line and a Gaussian
    low-pass of ``anchor_s`` [s] std of their difference (the start angle and the gyro's
    slowly walking bias). The filter's own tilt
    errs during the accelerations by what the guessed h and scale leave in the
    accelerometer, an error that follows the acceleration and took the scale 1-2 % off
    (low for a tall sensor, high for a short one); the gyro's integral does not see it."""
    if not np.all(np.isfinite(gyro_dps)):
        return np.radians(angle_deg), np.radians(np.gradient(angle_deg, t))
    g = np.radians(gyro_dps)
    th_g = np.concatenate([[0.0], np.cumsum(0.5 * (g[1:] + g[:-1]) * np.diff(t))])
    diff = np.radians(angle_deg) - th_g
    ok = np.isfinite(diff)
    if ok.sum() < 2:
        return np.radians(angle_deg), np.radians(np.gradient(angle_deg, t))
    # the constant bias as a line (a low-pass cut at the log's ends would bend a ramp by
    # the bias times the span), the rest through the low-pass, normalised per row
    line = np.polyval(np.polyfit(t[ok], diff[ok], 1), t)
    rest = np.where(ok, diff - line, 0.0)
    dt = float(np.median(np.diff(t)))
    m = int(min((len(t) - 1) // 2, math.ceil(4.0 * anchor_s / dt)))
    k = np.exp(-0.5 * (np.arange(-m, m + 1) * dt / anchor_s) ** 2)
    low = line + np.convolve(rest, k, "same") / np.convolve(ok.astype(float), k, "same")
    return th_g + low, g + np.gradient(low, t)


def _acc_tilt(t: np.ndarray, ax: np.ndarray, v: np.ndarray, angle_deg: np.ndarray, gravity: float) -> np.ndarray:
    """The accelerometer's tilt [deg] per sample, linearised about the filter's: sin(theta)
    = (a cos(theta) + h theta'' - ax) / g with a = v' from the encoders. h theta'' is left
    in: it is the sways' chatter (+-6 m/s^2 at 1000 Hz) and averages out over the anchor's
    seconds, as does the noise of a = v'. The filter's own tilt erred there by a slow 2-3
    deg at 1000 Hz after a stop (its h theta'' model does not keep up), which the anchor
    had passed on to both fits."""
    th = np.radians(angle_deg)
    w = np.gradient(th, t)
    acc_cos = np.gradient(v * np.cos(th), t) + v * w * np.sin(th)  # a cos(theta) = (v cos(theta))' + v theta' sin(theta)
    return angle_deg + np.degrees(((acc_cos - ax) / gravity - np.sin(th)) / np.cos(th))


def check_gyro_scale_std(value: float) -> float:
    """``value`` if it is a gyro sensitivity uncertainty :func:`identify_geometry` takes (a
    fraction in [0, 0.5)), else :class:`ParameterError` naming the setting."""
    if not 0.0 <= value < 0.5:
        raise ParameterError(f"{setting('gyro_scale_std')} must be a fraction in [0, 0.5), got {value!r}")
    return value


def identify_geometry(t, gyro, ax, az, enc, params: ModelAidedParams | None = None, iterations: int = 3,
                      window_s: float = 0.1, dynamics: RobotDynamics | None = None,
                      anchor_s: float = 10.0, gyro_scale_std: float = 0.005) -> GeometryFit:
    """Identify the accelerometer's height above the axle and the encoders' scale from a
    robot log (module doc): gyro [deg/s], ax, az [m/s^2] (nan: no reading), enc the encoder
    column of ``params.encoder`` [rad or m]. ``params`` holds the rest of the geometry and
    the guess to start from. ``gyro_scale_std`` is how well the gyro's sensitivity is known,
    a fraction (0.005: a calibrated MPU-6050; its datasheet's tolerance is 0.03): the tilt
    of the balancing sways is the gyro's, so its scale error passes about 1:1 into the
    encoders' scale, and both σ carry what the fit moves by when the gyro reads that much
    higher. A log without enough acceleration cannot tell h and says so.
    """
    check_gyro_scale_std(gyro_scale_std)
    p = params if params is not None else ModelAidedParams()
    t = np.asarray(t, dtype=float)
    gyro, ax, az, enc = (np.asarray(a, dtype=float) for a in (gyro, ax, az, enc))
    if len(t) < 2:
        raise ParameterError("the log is too short to identify the geometry")
    dt = float(np.median(np.diff(t)))
    kernels = [_gauss_kernels(dt, window_s / 4.0), _gauss_kernels(dt, window_s / 2.0)]
    n_k = len(kernels[1][0])
    if len(t) <= 4 * n_k:
        raise ParameterError(f"the log is too short to identify the geometry: {len(t)} samples, need > {4 * n_k}")
    # a sample at t_k reads the instant before the step's new motor command: the motion of
    # the step before, centred half a step earlier than the travel and the rate read at
    # t_k; the mean of two neighbours is the accelerometer centred at t_k
    ax_c = np.append(0.5 * (ax[:-1] + ax[1:]), ax[-1])
    # rows whose filter reaches past the log's ends or over a missing reading are not used
    skip = np.convolve((~np.isfinite(ax_c)).astype(float), np.ones(n_k), "same") > 0
    skip[:n_k // 2] = skip[-(n_k // 2):] = True

    unit = p.wheel_radius_m if p.encoder == "wheel" else 1.0
    r_body = p.wheel_radius_m if p.encoder == "wheel" else 0.0
    dyn = p.dyn_gain_mps2 != 0.0 or p.dyn_k_m != 0.0
    trav = enc * unit
    v_trav = np.gradient(trav, t)  # the travel is smooth (C1): central differences are exact enough
    # the scale's tilt is off the gyro's integral by a line over the log: the constant and
    # t columns' (:func:`_gyro_tilt`), so to first order no filter's tilt is in that fit
    tc = t - t.mean()
    moving = np.convolve(np.append(0.0, np.diff(enc) != 0), np.ones(len(kernels[0][0])), "same") > 0

    def regress(p, th, om, k0, k1, k2, ax_c=ax_c, tilt_g=None):
        def K(x, k=k0):
            return np.where(skip, np.nan, np.convolve(np.where(np.isfinite(x), x, 0.0), k, "same"))

        lags = 3 * len(k0)  # errors from the smoothing and the unmodelled last a few spans
        sn, cs = np.sin(th), np.cos(th)
        al = K(om, k1)
        scale, scale_std = p.encoder_scale, 0.0
        if dynamics is not None:
            # the sum of the equations of motion as they are (cos(theta) in m12 and the
            # centripetal term): the constant-coefficient model of the filter took the
            # scale 2-5 % low on pushes, and h with it. Products with a derivative are
            # written as derivatives of products (f theta'' = (f theta')' - f' theta'^2)
            q = dynamics
            # the gyro's tilt (:func:`_gyro_tilt`): the filter's errs with the acceleration
            thg, wg = tilt_g
            sg, cg = np.sin(thg), np.cos(thg)
            m12 = q.mlr * cg - q.two_nJ
            g1 = q.m11 + m12
            lhs = (K(g1 * v_trav, k1) + K(q.mlr * sg * wg * v_trav)) / q.r  # K * ((m11 + m12) s trav'' / r)
            f = g1 * r_body / q.r + m12 + q.m22
            rhs = (q.mgl * K(sg) + q.mlr * K(wg * wg * sg) - K(f * wg, k1)
                   - q.mlr * (r_body / q.r + 1.0) * K(sg * wg * wg))
            # the encoder's counts: white travel noise (resolution / sqrt 12) that the
            # smoothed second derivative in lhs carries, which attenuated the scale 0.2 %
            # at 500 Hz to 1.4 % at 100 Hz (errors in variables; module doc)
            # a wheel at rest reads one count throughout: no noise in rows whose span saw no
            # count change (a moving wheel's error is uniform over a count at any speed)
            noise = _encoder_noise(p.encoder_noise_m / abs(p.encoder_scale), dt, k0, k1,
                                   g1 / q.r, q.mlr * sg * wg / q.r) * moving[:, None, None]
            coef, std, _, _ = _trimmed_lstsq(np.column_stack([lhs, K(trav, k1), np.ones_like(lhs), K(tc)]), rhs, lags,
                                             noise=noise)
            if not coef[0] > 0:
                raise ParameterError("the encoders do not follow the robot's acceleration (a sign or a column mix-up?)")
            scale, scale_std = coef[0], std[0]
        elif dyn:
            u = p.dyn_gain_mps2 * K(sn) - (p.dyn_k_m + r_body) * al
            coef, std, _, _ = _trimmed_lstsq(np.column_stack([u, K(trav, k1), np.ones_like(u)]), K(trav, k2), lags)
            if not coef[0] > 0:
                raise ParameterError("the encoders do not follow the robot's acceleration (a sign or a column mix-up?)")
            scale, scale_std = 1.0 / coef[0], std[0] / coef[0] ** 2
        v = scale * v_trav + r_body * om  # the axle's speed over the floor
        acc_cos = K(v * cs, k1) + K(v * om * sn)  # K * (a cos(theta)), a = v'
        y = K(ax_c) + p.gravity_mps2 * K(sn) - acc_cos + p.offset_m * K(om ** 2)
        # within a step the motors' back-EMF bends a and theta'' in proportion to the
        # wheels' acceleration against the body, away from what the accelerometer read at
        # the step's start: that acceleration (K'' of the wheel travel against the body) is
        # a regressor of its own, its coefficient (dt / 2 times the damping) fitted
        rel = scale * trav - (p.wheel_radius_m * th if p.encoder == "x" else 0.0)
        A = np.column_stack([al, K(rel, k2), np.ones_like(al)])
        coef, std, m, res = _trimmed_lstsq(A, y, lags)
        return coef[0], std[0], scale, scale_std, res, m

    def tilts(p, g):
        """The tilt and rate [rad, rad/s] both fits use: gyro g's integral held to the
        accelerometer's tilt (:func:`_acc_tilt`, about the filter's run on g)."""
        est = ModelAidedTilt(p).run(t, g, ax, az, enc)
        acc = _acc_tilt(t, ax, p.encoder_scale * v_trav + r_body * np.radians(est.rate), est.angle, p.gravity_mps2)
        return _gyro_tilt(t, g, acc, anchor_s)

    fit = None
    for it in range(1, iterations + 1):
        # h's tilt too is the gyro's integral held to the accelerometer: the filter's tilt
        # (as h's tilt, or as the anchor) drifted 2-3 deg at 1000 Hz and had h refused there
        th, om = tilt_g = tilts(p, gyro)
        h, h_std, scale, scale_std, res, m = regress(p, th, om, *kernels[0], tilt_g=tilt_g)
        if not h_std < 0.05:
            raise ParameterError("the log has too little acceleration to tell the sensor's height (standard error "
                                 f"{h_std:.2g} m): record one with pushes or starts and stops")
        if not scale > 0:
            raise ParameterError("the encoders do not follow the accelerometer's acceleration (a sign or a "
                                 "column mix-up?)")
        if it == iterations:
            # what the fit at twice the window differs by is modelling error the regression
            # cannot see in its residuals
            h2, _, scale2, _, _, _ = regress(p, th, om, *kernels[1], tilt_g=tilt_g)
            # the instant a reading stands for within a control step is known to half a
            # step (the motor's command changes at the step, the accelerometer reads before
            # it): what h moves by when the reading is moved by half a step is modelling
            # error too. On pushes it is the largest term, about the error itself
            h3 = regress(p, th, om, *kernels[0], ax_c=ax, tilt_g=tilt_g)[0]
            # the gyro's scale is known to gyro_scale_std only: the fit on a gyro reading
            # that much higher, filter and all (a gyro 0.5 % / 2 % high took the scale
            # 0.5 % / 1.7-2 % high, z up to +7 / +22 with no such term)
            h4, scale4 = h, scale
            if gyro_scale_std > 0:
                tilt4 = tilts(p, gyro * (1.0 + gyro_scale_std))
                h4, _, scale4, _, _, _ = regress(p, *tilt4, *kernels[0], tilt_g=tilt4)
            h_std = math.sqrt(h_std ** 2 + (h - h2) ** 2 + (h - h3) ** 2 + (h - h4) ** 2)
            # the scale's sum of the equations of motion has no motor torque in it, so no
            # step timing either (a half-step term there was 3-5x the error at 100 Hz):
            # the window's term and the gyro scale's
            scale_std = math.sqrt(scale_std ** 2 + (scale - scale2) ** 2 + (scale - scale4) ** 2)
        fit = GeometryFit(float(h), float(h_std), float(scale), float(scale_std),
                          float(np.degrees(np.sqrt(np.mean(res ** 2)) / p.gravity_mps2)), int(m.sum()), it)
        p = p.replace(height_m=float(np.clip(fit.height_m, -2.0, 2.0)), encoder_scale=fit.encoder_scale)
    return fit
