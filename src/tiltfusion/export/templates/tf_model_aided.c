/* tf_model_aided.c - model-aided tilt (see tf_model_aided.h), exported by tiltfusion ${version}. */
#include "tf_model_aided.h"

#define TFM_D2R ${d2r}
#define TFM_R2D ${r2d}

void tf_model_aided_init(tf_model_aided *f)
{
${init_consts}
${init_state}
    f->angle = f->rate = f->drift = f->angle_var = f->axle_acc = 0.0f;
    f->correction = NAN;
}

int tf_model_aided_update(tf_model_aided *f, float gyro_dps, float ax, float az, float enc, float dt_s)
{
    float gyro = gyro_dps, dt = dt_s;
${update}
    f->angle = angle;
    f->rate = gyro - drift;
    f->drift = drift;
    f->angle_var = p00;
    f->axle_acc = acc;
    f->correction = corr;
    (void)s;
    (void)y;
    (void)corr_var;
    return 0;
}
