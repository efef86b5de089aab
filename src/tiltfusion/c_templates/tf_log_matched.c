/* tf_log_matched.c - run the exported model-matched filter on a log on the PC, as `tiltfusion filter`
 * does, to check an export before flashing it. Exported by tiltfusion.
 *
 *   cc -std=c99 -O2 -I.. tf_log_matched.c ../tf_matched.c -lm -o tf_log_matched
 *   ./tf_log_matched log.csv > est.csv
 *
 * Reads a log with a header line and the columns t [s], gyro [deg/s], incl [deg] (in any
 * order, others ignored; an empty or nan incl is no reading) and writes
 * t,angle,rate,drift,angle_std,drift_std, one row per input row. Time steps are taken
 * in double from the time stamps, as firmware takes them from an integer timer.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>

#include "tf_matched.h"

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

int main(int argc, char **argv)
{
    static char line[MAX_LINE];
    char *fields[MAX_FIELDS], *end;
    FILE *in;
    tf_matched f;
    int n, it, ig, ii, row = 1, first = 1;
    double t, t_prev = 0.0;

    if (argc != 2) {
        fprintf(stderr, "usage: %s LOG.csv > EST.csv\n", argv[0]);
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
    it = column(fields, n, "t");
    ig = column(fields, n, "gyro");
    ii = column(fields, n, "incl");
    if (it < 0 || ig < 0 || ii < 0) {
        fprintf(stderr, "%s: need the columns t, gyro [deg/s] and incl [deg]\n", argv[1]);
        return 2;
    }
    tf_matched_init(&f);
    printf("t,angle,rate,drift,angle_std,drift_std\n");
    while (fgets(line, sizeof line, in)) {
        float gyro, incl;
        row++;
        if (line[0] == '\n' || line[0] == '\r')
            continue;
        if (split(line, fields) < n) {
            fprintf(stderr, "%s:%d: too few fields\n", argv[1], row);
            return 2;
        }
        t = strtod(fields[it], &end);
        gyro = (float)strtod(fields[ig], &end);
        incl = fields[ii][0] ? (float)strtod(fields[ii], &end) : (float)strtod("nan", &end);
        tf_matched_update(&f, gyro, incl, first ? 0.0f : (float)(t - t_prev));
        first = 0;
        t_prev = t;
        printf("%.10g,%.9g,%.9g,%.9g,%.9g,%.9g\n", t, f.angle, f.rate, f.drift, sqrtf(f.angle_var),
               sqrtf(f.drift_var));
    }
    fclose(in);
    return 0;
}
