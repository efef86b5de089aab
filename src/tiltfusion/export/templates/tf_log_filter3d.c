/* tf_log_filter3d.c - run the exported 3-D tilt filter on a 6-axis log on the PC, as
 * `tiltfusion filter LOG --tilt3d` does, to check an export before flashing it. Exported
 * by tiltfusion.
 *
 *   cc -std=c99 -O2 -I.. tf_log_filter3d.c ../tf_tilt3d.c -lm -o tf_log_filter3d
 *   ./tf_log_filter3d imu_log.csv > est.csv
 *
 * Reads a log with a header line and the columns t [s], gx, gy, gz [deg/s], ax, ay, az
 * [m/s^2] (in any order, others ignored; an empty or nan accelerometer value is no
 * reading, the row a gyro-only step) and writes `filter --tilt3d`'s columns
 * t,pitch,roll,up_x,up_y,up_z,qw,qx,qy,qz,bias_x,bias_y,bias_z,tilt_std,bias_std_x,
 * bias_std_y,bias_std_z,at_rest, one row per input row. Time steps are taken in double
 * from the time stamps, as firmware takes them from an integer timer.
 */
#include "tf_csv_io.h"
#include "tf_tilt3d.h"

int main(int argc, char **argv)
{
    static const char *const names[7] = {"t", "gx", "gy", "gz", "ax", "ay", "az"};
    tf_csv c;
    tf_tilt3d f;
    int col[7], r, first = 1;
    double t, t_prev = 0.0;

    if (tf_csv_open(&c, argc, argv, "IMU_LOG.csv > EST.csv") ||
        tf_csv_columns(&c, names, 7, col, "need the columns t, gx, gy, gz [deg/s] and ax, ay, az [m/s^2]"))
        return 2;
    tf_tilt3d_init(&f, 0);
    printf("t,pitch,roll,up_x,up_y,up_z,qw,qx,qy,qz,bias_x,bias_y,bias_z,tilt_std,bias_std_x,bias_std_y,"
           "bias_std_z,at_rest\n");
    while ((r = tf_csv_next(&c)) > 0) {
#define V(k) ((float)tf_csv_value(c.fields[col[k]]))
        t = strtod(c.fields[col[0]], NULL);
        if (tf_tilt3d_update(&f, V(1), V(2), V(3), V(4), V(5), V(6), first ? 0.0f : (float)(t - t_prev)) != 0) {
            fprintf(stderr, "%s:%d: time stamps must increase\n", c.path, c.row);
            fclose(c.in);
            return 2;
        }
#undef V
        first = 0;
        t_prev = t;
        printf("%.10g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%d\n", t,
               f.pitch, f.roll, f.up[0], f.up[1], f.up[2], f.q[0], f.q[1], f.q[2], f.q[3], f.bias[0], f.bias[1],
               f.bias[2], tf_tilt3d_tilt_std(&f), tf_tilt3d_bias_std(&f, 0), tf_tilt3d_bias_std(&f, 1),
               tf_tilt3d_bias_std(&f, 2), f.at_rest);
    }
    fclose(c.in);
    return r < 0 ? 2 : 0;
}
