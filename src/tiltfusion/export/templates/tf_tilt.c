/* tf_tilt.c - single-axis tilt Kalman filter exported by tiltfusion; see tf_tilt.h.
 *
 * tf_tilt_update's body between "the step" and "end of the step" is generated: it is
 * tiltfusion's kalman_step (estimators/kalman_equations.py, Gao et al. 2010, eq. (5)-(7)),
 * translated statement by statement (export/codegen.py) from the function numba compiles
 * for the Python filter. Edit the Python, not this.
 */
#include <math.h>

#include "tf_tilt.h"

/* Two-float sums: the angle, the drift and the innovation are kept as hi + lo, so the small
 * increment of every step does not lose its rounding error. A float32 angle of 30 deg rounds
 * by up to 1e-6 deg a step; the compensation keeps that from adding up over long runs.
 * (Knuth's two-sum, then a renormalisation; do not compile with -ffast-math.)
 * -DTF_TILT_COMPENSATED=0 makes them plain sums: with TF_TILT_REAL=double the step is then
 * the Python filter's operations one for one (the PC checks and benchmarks/run.py). */
#ifndef TF_TILT_COMPENSATED
#define TF_TILT_COMPENSATED 1
#endif

typedef struct {
    tf_tilt_real hi, lo;
} tf_tilt_f2;

static inline tf_tilt_f2 tf_tilt_f2_of(tf_tilt_real x)
{
    tf_tilt_f2 r;
    r.hi = x;
    r.lo = 0.0f;
    return r;
}

static inline tf_tilt_f2 tf_tilt_f2_neg(tf_tilt_f2 a)
{
    a.hi = -a.hi;
    a.lo = -a.lo;
    return a;
}

static inline tf_tilt_f2 tf_tilt_f2_addf(tf_tilt_f2 a, tf_tilt_real x)  /* a + x, its rounding kept */
{
#if TF_TILT_COMPENSATED
    tf_tilt_f2 r;
    tf_tilt_real s = a.hi + x;
    tf_tilt_real b = s - a.hi;
    tf_tilt_real err = (a.hi - (s - b)) + (x - b);
    tf_tilt_real l = a.lo + err;
    r.hi = s + l;
    r.lo = l - (r.hi - s);
    return r;
#else
    a.hi = a.hi + x;  /* lo stays 0 */
    return a;
#endif
}

void tf_tilt_init(tf_tilt *f, const tf_tilt_params *p)
{
    static const tf_tilt_params tuned = TF_TILT_PARAMS_TUNED;
    f->p = p ? *p : tuned;
    f->angle = f->p.angle0;
    f->drift = f->p.drift0;
    f->angle_lo = f->drift_lo = 0.0f;
    f->rate = 0.0f;
    f->innovation = 0.0f;
    f->innovation_var = 0.0f;
    f->p00 = f->p.p0_angle;
    f->p01 = 0.0f;
    f->p11 = f->p.p0_drift;
    f->gyro_prev = 0.0f;
}

void tf_tilt_update(tf_tilt *f, tf_tilt_real gyro, tf_tilt_real incl, tf_tilt_real dt)
{
    const tf_tilt_params *p = &f->p;
    tf_tilt_f2 angle, drift;
    tf_tilt_real p00 = f->p00, p01 = f->p01, p11 = f->p11, gyro_prev = f->gyro_prev, r = p->r;
${locals}
    angle.hi = f->angle;
    angle.lo = f->angle_lo;
    drift.hi = f->drift;
    drift.lo = f->drift_lo;

    /* the step */
${step}
    /* end of the step */

    f->angle = angle.hi;
    f->angle_lo = angle.lo;
    f->drift = drift.hi;
    f->drift_lo = drift.lo;
    f->p00 = p00;
    f->p01 = p01;
    f->p11 = p11;
    f->innovation = ${innovation};
    f->innovation_var = s;
    f->gyro_prev = gyro;
    f->rate = gyro - drift.hi;
}

void tf_tilt_predict(tf_tilt *f, tf_tilt_real gyro_dps, tf_tilt_real dt_s)
{
    tf_tilt_update(f, gyro_dps, NAN, dt_s);
}

tf_tilt_real tf_tilt_angle_std(const tf_tilt *f)
{
    return TF_TILT_SQRT(f->p00);
}

tf_tilt_real tf_tilt_drift_std(const tf_tilt *f)
{
    return TF_TILT_SQRT(f->p11);
}
