/* tf_log_filter3d.c - run the exported 3-D tilt filter on a 6-axis log on the PC, as
 * `tiltfusion filter LOG --tilt2d` does, to check an export before flashing it. Exported
 * by tiltfusion.
 *
 *   cc -std=c99 -O2 -I.. tf_log_filter3d.c ../tf_tilt3d.c -lm -o tf_log_filter3d
 *   ./tf_log_filter3d imu_log.csv > est.csv
 *
 * Reads a log with a header line and the columns t [s], gx, gy, gz [deg/s], ax, ay, az
 * [m/s^2] (in any order, others ignored; an empty or nan accelerometer value is no
 * reading, the row a gyro-only step) and writes `filter --tilt2d`'s columns
 * t,pitch,roll,up_x,up_y,up_z,qw,qx,qy,qz,bias_x,bias_y,bias_z,tilt_std,bias_std_x,
 * bias_std_y,bias_std_z,at_rest, one row per input row. Time steps are taken in double
 * from the time stamps, as firmware takes them from an integer timer.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tf_tilt3d.h"

#define MAX_LINE 4096
#define MAX_FIELDS 64

static int split(char *line, char **fields)
{
    int n = 0;
    char *p = line;
    fields[n++] = p;
    for (; *p && n < MAX_FIELDS; p++) {
        if (*p == ',') {
            *p = '\0';
            fields[n++] = p + 1;
        } else if (*p == '\n' || *p == '\r') {
            *p = '\0';
            break;
        }
    }
    for (; *p; p++)
        if (*p == '\n' || *p == '\r')
            *p = '\0';
    return n;
}

static int column(char **fields, int n, const char *name)
{
    int i;
    for (i = 0; i < n; i++)
        if (strcmp(fields[i], name) == 0)
            return i;
    return -1;
}

static float value(const char *text)
{
    char *end;
    return text[0] ? (float)strtod(text, &end) : (float)strtod("nan", &end);
}

int main(int argc, char **argv)
{
    static const char *names[7] = {"t", "gx", "gy", "gz", "ax", "ay", "az"};
    static char line[MAX_LINE];
    char *fields[MAX_FIELDS], *end;
    FILE *in;
    tf_tilt3d f;
    int n, k, col[7], row = 1, first = 1;
    double t, t_prev = 0.0;

    if (argc != 2) {
        fprintf(stderr, "usage: %s IMU_LOG.csv > EST.csv\n", argv[0]);
        return 2;
    }
    in = fopen(argv[1], "r");
    if (!in) {
        perror(argv[1]);
        return 2;
    }
    if (!fgets(line, sizeof line, in)) {
        fprintf(stderr, "%s: empty file\n", argv[1]);
        return 2;
    }
    n = split(line, fields);
    for (k = 0; k < 7; k++) {
        col[k] = column(fields, n, names[k]);
        if (col[k] < 0) {
            fprintf(stderr, "%s: need the columns t, gx, gy, gz [deg/s] and ax, ay, az [m/s^2]\n", argv[1]);
            return 2;
        }
    }
    tf_tilt3d_init(&f, 0);
    printf("t,pitch,roll,up_x,up_y,up_z,qw,qx,qy,qz,bias_x,bias_y,bias_z,tilt_std,bias_std_x,bias_std_y,"
           "bias_std_z,at_rest\n");
    while (fgets(line, sizeof line, in)) {
        row++;
        if (line[0] == '\n' || line[0] == '\r')
            continue;
        if (split(line, fields) < n) {
            fprintf(stderr, "%s:%d: too few fields\n", argv[1], row);
            return 2;
        }
        t = strtod(fields[col[0]], &end);
        if (tf_tilt3d_update(&f, value(fields[col[1]]), value(fields[col[2]]), value(fields[col[3]]),
                             value(fields[col[4]]), value(fields[col[5]]), value(fields[col[6]]),
                             first ? 0.0f : (float)(t - t_prev)) != 0) {
            fprintf(stderr, "%s:%d: time stamps must increase\n", argv[1], row);
            return 2;
        }
        first = 0;
        t_prev = t;
        printf("%.10g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%d\n", t,
               f.pitch, f.roll, f.up[0], f.up[1], f.up[2], f.q[0], f.q[1], f.q[2], f.q[3], f.bias[0], f.bias[1],
               f.bias[2], tf_tilt3d_tilt_std(&f), tf_tilt3d_bias_std(&f, 0), tf_tilt3d_bias_std(&f, 1),
               tf_tilt3d_bias_std(&f, 2), f.at_rest);
    }
    fclose(in);
    return 0;
}
