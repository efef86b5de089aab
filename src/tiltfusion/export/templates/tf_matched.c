/* tf_matched.c - the model-matched tilt filter; see tf_matched.h. Exported by tiltfusion ${version}. */
#include "tf_matched.h"

#define TFM_D2R ${d2r}
#define TFM_R2D ${r2d}
#define TFM_HNM ${hnm}  /* mean of a half-normal variable of scale 1 */

void tf_matched_init(tf_matched *f)
{
${init_state}
    f->angle = f->th;
    f->rate = 0.0f;
    f->drift = f->b;
    f->angle_var = f->p00;
    f->drift_var = f->p11;
    f->innovation = NAN;
    f->innovation_var = NAN;
}

void tf_matched_update(tf_matched *f, float gyro_dps, float incl_deg, float dt_s)
{
    const float gyro = gyro_dps, dt = dt_s;
    float incl = incl_deg;
${update}
    f->angle = th;
    f->rate = gyro - b;
    f->drift = b;
    f->angle_var = p00;
    f->drift_var = p11;
    f->innovation = y;
    f->innovation_var = s;
}
