/* tf_log_model_aided.c - run the exported model-aided filter on a robot log on the PC, as
 * `tiltfusion filter LOG` does for a log with an encoder column, to check an export
 * before flashing it. Exported by tiltfusion.
 *
 *   cc -std=c99 -O2 -I.. tf_log_model_aided.c ../tf_model_aided.c -lm -o tf_log_model_aided
 *   ./tf_log_model_aided < robot_log.csv > est.csv
 *
 * Reads, after a header line, rows t [s], gyro [deg/s], ax, az [m/s^2], enc [rad or m]
 * (in that order; an empty or nan accelerometer value is no reading) and writes
 * t,angle,rate,drift,angle_std,axle_acc, one row per input row.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "tf_model_aided.h"

int main(void)
{
    char line[1024];
    double t, t_prev = 0.0;
    double v[4];
    int first = 1;
    tf_model_aided f;
    tf_model_aided_init(&f);
    if (!fgets(line, sizeof line, stdin))
        return 1;
    printf("t,angle,rate,drift,angle_std,axle_acc\n");
    while (fgets(line, sizeof line, stdin)) {
        char *p = line, *end;
        int k;
        t = strtod(p, &end);
        if (end == p)
            continue;
        for (k = 0; k < 4; k++) {
            p = end + 1;
            v[k] = strtod(p, &end);
            if (end == p)
                v[k] = NAN;
        }
        if (tf_model_aided_update(&f, (float)v[0], (float)v[1], (float)v[2], (float)v[3],
                                  first ? 0.0f : (float)(t - t_prev)) != 0) {
            fprintf(stderr, "time stamps must increase: %.9g after %.9g\n", t, t_prev);
            return 2;
        }
        first = 0;
        t_prev = t;
        printf("%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", t, (double)f.angle, (double)f.rate, (double)f.drift,
               sqrt((double)f.angle_var), (double)f.axle_acc);
    }
    return 0;
}
