/* tf_tilt3d.c - 3-D tilt filter exported by tiltfusion; see tf_tilt3d.h.
 *
 * tf_tilt3d_update's body between "the step" and "end of the step" is generated: it is
 * tiltfusion's Tilt3D step (the functions of estimators/tilt3d_step.py, c_step), flattened
 * as numba compiles it for the Python filter (estimators/flatten.py) and translated
 * statement by statement (export/codegen.py). Edit the Python, not this.
 */
#include <math.h>
#include <stdint.h>

#include "tf_tilt3d.h"

#define TF3_D2R ${d2r}
#define TF3_R2D ${r2d}
#define TF3_P0_VEL ${p0_vel}  /* initial velocity variance [(m/s)^2] */
/* pi/2 in three parts (Cody and Waite, as Cephes' sinf): k times each is exact for the k here */
#define TF3_HALF_PI_1 1.5703125f
#define TF3_HALF_PI_2 4.837512969970703125e-4f
#define TF3_HALF_PI_3 7.54978995489188216e-8f

/* sin and cos of x [rad] in float32 without libm: x = k pi/2 + r, |r| <= pi/4, and the
 * Taylor series of r (its first omitted terms, r^11/11! and r^12/12!, are under 2e-9).
 * The step takes them for the first tilt and for turns of over 0.2 rad in one sample. */
static void tf3_sincos(float x, float *s, float *c)
{
    float kf, r, r2, sr, cr;
    long k;  /* up to 6.4e5: more than a 16-bit int */
    if (!(x > -1e6f && x < 1e6f)) {  /* NaN stays NaN; a turn of 1e6 rad in a sample (a broken dt): none */
        *s = x != x ? x : 0.0f;
        *c = x != x ? x : 1.0f;
        return;
    }
    kf = x * 0.636619772f;
    kf = kf >= 0.0f ? kf + 0.5f : kf - 0.5f;
    k = (long)kf;
    r = ((x - (float)k * TF3_HALF_PI_1) - (float)k * TF3_HALF_PI_2) - (float)k * TF3_HALF_PI_3;
    r2 = r * r;
    sr = r * (1.0f - r2 * (1.0f / 6.0f - r2 * (1.0f / 120.0f - r2 * (1.0f / 5040.0f - r2 * (1.0f / 362880.0f)))));
    cr = 1.0f - r2 * (0.5f - r2 * (1.0f / 24.0f - r2 * (1.0f / 720.0f - r2 * (1.0f / 40320.0f - r2 * (1.0f / 3628800.0f)))));
    switch (k & 3) {
    case 0: *s = sr; *c = cr; break;
    case 1: *s = cr; *c = -sr; break;
    case 2: *s = -sr; *c = -cr; break;
    default: *s = -cr; *c = sr; break;
    }
}

static float tf3_sinf(float x)
{
    float s, c;
    tf3_sincos(x, &s, &c);
    return s;
}

static float tf3_cosf(float x)
{
    float s, c;
    tf3_sincos(x, &s, &c);
    return c;
}

/* exp(x) in float32 without libm: x = n ln2 + r, |r| <= ln2/2, the Taylor series of r to
 * r^8 (relative error under 1e-9), times 2^n. The step takes it for exp(-dt/vel_tau_s)
 * when dt/vel_tau_s >= 0.01 (long steps). */
static float tf3_expf(float x)
{
    float nf, r, y;
    int n;
    if (x != x)
        return x;
    if (x < -104.0f)
        return 0.0f;
    if (x > 89.0f)
        return INFINITY;
    nf = x * 1.44269504f;
    nf = nf >= 0.0f ? nf + 0.5f : nf - 0.5f;
    n = (int)nf;
    r = (x - (float)n * 0.693359375f) + (float)n * 2.12194440e-4f;  /* ln2 in two parts (Cephes' expf) */
    y = 1.0f + r * (1.0f + r * (0.5f + r * (1.0f / 6.0f + r * (1.0f / 24.0f + r * (1.0f / 120.0f + r * (
        1.0f / 720.0f + r * (1.0f / 5040.0f + r * (1.0f / 40320.0f))))))));
    for (; n > 0; n--)
        y *= 2.0f;
    for (; n < 0; n++)
        y *= 0.5f;
    return y;
}

/* Two-float arithmetic: a value hi + lo carries 48 bits (|lo| <= half an ulp of hi).
 * The attitude quaternion, the gyro bias and the bias block of the covariance are kept so:
 * each takes a small increment every sample, whose float32 rounding would otherwise add
 * up over a long run (docs/export-c.md). Error-free transformations: Knuth's two-sum and
 * Dekker's two-product, split by masking the low 12 bits (no product in the split, so a
 * compiler that contracts a * b + c into an FMA changes nothing). */
typedef tf_tilt3d_f2 tf3_f2;

static inline tf3_f2 tf3_of(float x)
{
    tf3_f2 r;
    r.hi = x;
    r.lo = 0.0f;
    return r;
}

static inline tf3_f2 tf3_sum(float a, float b)  /* a + b exactly (two-sum) */
{
    tf3_f2 r;
    float s = a + b, bb = s - a;
    r.hi = s;
    r.lo = (a - (s - bb)) + (b - bb);
    return r;
}

static inline tf3_f2 tf3_diff(float a, float b)
{
    return tf3_sum(a, -b);
}

static inline tf3_f2 tf3_norm(float hi, float lo)  /* hi + lo renormalised, |hi| >= |lo| */
{
    tf3_f2 r;
    r.hi = hi + lo;
    r.lo = lo - (r.hi - hi);
    return r;
}

static inline tf3_f2 tf3_neg(tf3_f2 a)
{
    a.hi = -a.hi;
    a.lo = -a.lo;
    return a;
}

static inline tf3_f2 tf3_addf(tf3_f2 a, float b)
{
    tf3_f2 s = tf3_sum(a.hi, b);
    return tf3_norm(s.hi, s.lo + a.lo);
}

static inline tf3_f2 tf3_add(tf3_f2 a, tf3_f2 b)
{
    tf3_f2 s = tf3_sum(a.hi, b.hi);
    return tf3_norm(s.hi, s.lo + (a.lo + b.lo));
}

static inline tf3_f2 tf3_sub(tf3_f2 a, tf3_f2 b)
{
    return tf3_add(a, tf3_neg(b));
}

static inline float tf3_hi12(float a)  /* a with its low 12 significand bits cleared */
{
    union { float f; uint32_t u; } v;
    v.f = a;
    v.u &= 0xFFFFF000u;
    return v.f;
}

static inline tf3_f2 tf3_prod(float a, float b)  /* a * b exactly (two-product) */
{
    tf3_f2 r;
    float ah = tf3_hi12(a), al = a - ah, bh = tf3_hi12(b), bl = b - bh;
    r.hi = a * b;
    r.lo = (((ah * bh - r.hi) + ah * bl) + al * bh) + al * bl;
    return r;
}

static inline tf3_f2 tf3_scale(tf3_f2 a, float b)  /* b a power of two: exact */
{
    a.hi *= b;
    a.lo *= b;
    return a;
}

static inline tf3_f2 tf3_mul(tf3_f2 a, tf3_f2 b)
{
    tf3_f2 p = tf3_prod(a.hi, b.hi);
    return tf3_norm(p.hi, p.lo + (a.hi * b.lo + a.lo * b.hi));
}

static inline tf3_f2 tf3_div(tf3_f2 a, tf3_f2 b)
{
    float q1 = a.hi / b.hi;
    tf3_f2 r = tf3_sub(a, tf3_mul(b, tf3_of(q1)));
    return tf3_norm(q1, r.hi / b.hi);
}

void tf_tilt3d_init(tf_tilt3d *f, const tf_tilt3d_params *p)
{
    static const tf_tilt3d_params tuned = TF_TILT3D_PARAMS_TUNED;
    const float d2 = TF3_D2R * TF3_D2R;
    int i;
    f->p = p ? *p : tuned;
    p = &f->p;
    /* Tilt3DParams.constants(): the densities in SI units and radians */
${init_consts}
    /* Tilt3D.reset(): the quaternion 1, everything else 0 */
${init_state}
    f->pitch = f->roll = f->nis = f->tilt_var = NAN;
    for (i = 0; i < 3; i++)
        f->up[i] = f->bias[i] = NAN;
    for (i = 0; i < 4; i++)
        f->q[i] = NAN;
    f->at_rest = 0;
}

int tf_tilt3d_update(tf_tilt3d *f, float gx, float gy, float gz, float ax, float ay, float az, float dt)
{
${update}
${outputs}
    return 0;
}

float tf_tilt3d_tilt_std(const tf_tilt3d *f)
{
    return sqrtf(f->tilt_var);
}

float tf_tilt3d_bias_std(const tf_tilt3d *f, int axis)
{
    float v = axis == 0 ? ${p22} : axis == 1 ? ${p33} : ${p44};
    return sqrtf(v) * TF3_R2D;
}
