/* ${log_program}.c - run the exported ${log_what} on a log on the PC, as `tiltfusion filter`
 * does, to check an export before flashing it. Exported by tiltfusion.
 *
 *   cc -std=c99 -O2 -I.. ${log_program}.c ../tf_${log_name}.c -lm -o ${log_program}
 *   ./${log_program} log.csv > est.csv
 *
 * Reads a log with a header line and the columns t [s], gyro [deg/s], incl [deg] (in any
 * order, others ignored; an empty or nan incl is no reading) and writes
 * t,angle,rate,drift,angle_std,drift_std, one row per input row. Time steps are taken
 * in double from the time stamps, as firmware takes them from an integer timer.
 */
${log_includes}#include "tf_csv_io.h"
#include "tf_${log_name}.h"

int main(int argc, char **argv)
{
    static const char *const names[3] = {"t", "gyro", "incl"};
    tf_csv c;
    tf_${log_name} f;
    int col[3], r, first = 1;
    double t, t_prev = 0.0;

    if (tf_csv_open(&c, argc, argv, "LOG.csv > EST.csv") ||
        tf_csv_columns(&c, names, 3, col, "need the columns t, gyro [deg/s] and incl [deg]"))
        return 2;
    tf_${log_name}_init(&f${log_init_args});
    printf("t,angle,rate,drift,angle_std,drift_std\n");
    while ((r = tf_csv_next(&c)) > 0) {
        float gyro, incl;
        t = strtod(c.fields[col[0]], NULL);
        gyro = (float)strtod(c.fields[col[1]], NULL);
        incl = (float)tf_csv_value(c.fields[col[2]]);
        tf_${log_name}_update(&f, gyro, incl, first ? 0.0f : (float)(t - t_prev));
        first = 0;
        t_prev = t;
        printf("%.10g,%.9g,%.9g,%.9g,%.9g,%.9g\n", t, f.angle, f.rate, f.drift, ${log_angle_std},
               ${log_drift_std});
    }
    fclose(c.in);
    return r < 0 ? 2 : 0;
}
