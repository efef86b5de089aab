/* tf_tilt.c - single-axis tilt Kalman filter exported by tiltfusion; see tf_tilt.h. */
#include <math.h>

#include "tf_tilt.h"

/* *hi + *lo += x, keeping the rounding error in *lo (Knuth's two-sum, then a
 * renormalisation). A float32 angle of 30 deg rounds every step by up to 1e-6 deg; the
 * compensation keeps that from adding up over long runs. */
static void add_compensated(float *hi, float *lo, float x)
{
    float s = *hi + x;
    float b = s - *hi;
    float err = (*hi - (s - b)) + (x - b);
    float l = *lo + err;
    *hi = s + l;
    *lo = l - (*hi - s);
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
    f->p00 = f->p.p0_angle;
    f->p01 = 0.0f;
    f->p11 = f->p.p0_drift;
    f->gyro_prev = 0.0f;
}

static void step(tf_tilt *f, float gyro, float incl, int have_reading, float dt)
{
    const tf_tilt_params *p = &f->p;
    float g = p->gyro_previous ? f->gyro_prev : gyro;
    float a = 1.0f, p01_dt, s;

    /* predict: angle += dt (g - drift); drift relaxes to its target (eq. (7)) */
    add_compensated(&f->angle, &f->angle_lo, dt * ((g - f->drift) - f->drift_lo));
    if (p->drift_inv_T != 0.0f) {
        a = 1.0f / (1.0f + dt * p->drift_inv_T);
        /* a (drift + dt target / T) - drift, written as an increment to compensate it */
        add_compensated(&f->drift, &f->drift_lo, a * dt * p->drift_inv_T * (p->drift_target - f->drift));
    }
    /* P <- F P F' + Qd,  F = [[1, -dt], [0, a]], as three numbers: P stays symmetric */
    p01_dt = f->p01 - dt * f->p11;
    f->p00 = f->p00 + dt * (p->q_angle - f->p01 - p01_dt);
    f->p01 = a * p01_dt;
    f->p11 = a * a * f->p11 + p->q_drift * dt;

    if (have_reading) {
        float y, k0, k1;
        s = f->p00 + p->r;
        y = (incl - f->angle) - f->angle_lo;
        k0 = f->p00 / s;
        k1 = f->p01 / s;
        add_compensated(&f->angle, &f->angle_lo, k0 * y);
        add_compensated(&f->drift, &f->drift_lo, k1 * y);
        f->p11 = f->p11 - k1 * f->p01;
        f->p00 = k0 * p->r;  /* (1 - k0) p00 without the subtraction */
        f->p01 = k1 * p->r;
        f->innovation = y;
    }
    f->gyro_prev = gyro;
    f->rate = gyro - f->drift;
}

void tf_tilt_update(tf_tilt *f, float gyro_dps, float incl_deg, float dt_s)
{
    step(f, gyro_dps, incl_deg, incl_deg == incl_deg /* not NaN */, dt_s);
}

void tf_tilt_predict(tf_tilt *f, float gyro_dps, float dt_s)
{
    step(f, gyro_dps, 0.0f, 0, dt_s);
}

float tf_tilt_angle_std(const tf_tilt *f)
{
    return sqrtf(f->p00);
}

float tf_tilt_drift_std(const tf_tilt *f)
{
    return sqrtf(f->p11);
}
