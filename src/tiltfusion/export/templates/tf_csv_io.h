/* tf_csv_io.h - the CSV input and output every exported program shares, written once.
 * Exported by tiltfusion; header only (static inline functions: unused ones cost nothing), no malloc.
 *
 * The sketches (define TF_CSV_SERIAL before including it; Arduino's Serial and micros()):
 *   tf_serial_begin(header)           setup(): the port at 115200 baud, the CSV header line (0: none)
 *   tf_every(&period, PERIOD_US, step) loop(): step(now, dt) every PERIOD_US
 *   tf_csv_print_seconds(us)          t [s] with 6 decimals from integer microseconds
 *   tf_csv_print_values(v, n, digits) ",v[0],v[1],..." with that many decimals
 *   tf_csv_println_values(v, n, digits) the same, ending the line (n >= 1)
 *   tf_csv_println_imu(us, g, a, est, n) a line of the 6-axis log: t,gx,gy,gz,ax,ay,az, then est[0..n-1]
 *
 * The log filters on the PC (extras/tf_log_*.c; C99 stdio):
 *   tf_csv c; tf_csv_open(&c, argc, argv, "LOG.csv > EST.csv")   the file and its header line
 *   tf_csv_columns(&c, names, k, col, "need the columns ...")     the index of each named column
 *   while ((r = tf_csv_next(&c)) > 0) ... tf_csv_value(c.fields[col[i]]) ...
 * Each reports its error as `FILE[:ROW]: what` on stderr and returns 2 (tf_csv_next: -1).
 */
#ifndef TF_CSV_IO_H
#define TF_CSV_IO_H

#ifdef TF_CSV_SERIAL

static inline void tf_serial_begin(const char *header)
{
    Serial.begin(115200);
    if (header)
        Serial.println(header);
}

/* When the last good step was (micros()) and whether there was one. */
typedef struct {
    unsigned long last_us;
    int started;
} tf_period;

/* loop()'s fixed rate: once period_us have passed since the last good step, step(now, dt) with
 * dt [s] since it (0 at the first); micros() wraps at 2^32 us, so the difference is unsigned
 * 32-bit. A step that returns 0 (a failed sensor read) is tried again at the next call, and
 * the step after it spans the time since the last good one. */
static inline void tf_every(tf_period *p, unsigned long period_us, int (*step)(unsigned long now, float dt))
{
    unsigned long now = micros();
    uint32_t since = (uint32_t)(now - p->last_us);
    if (p->started && since < period_us)
        return;
    if (!step(now, p->started ? (float)since * 1e-6f : 0.0f))
        return;
    p->last_us = now;
    p->started = 1;
}

static inline void tf_csv_print_seconds(unsigned long us)
{
    /* t [s] with 6 decimals from the integer microseconds (a float would lose them) */
    unsigned long frac = us % 1000000UL;
    Serial.print(us / 1000000UL);
    Serial.print('.');
    for (unsigned long d = 100000UL; d > 1 && frac < d; d /= 10)
        Serial.print('0');
    Serial.print(frac);
}

static inline void tf_csv_print_values(const float *v, int n, int digits)
{
    for (int i = 0; i < n; i++) {
        Serial.print(',');
        Serial.print(v[i], digits);
    }
}

static inline void tf_csv_println_values(const float *v, int n, int digits)
{
    tf_csv_print_values(v, n - 1, digits);
    Serial.print(',');
    Serial.println(v[n - 1], digits);
}

/* The 6-axis log the MPU-6050 sketches print (`tiltfusion stream` reads it): t [s], the gyro
 * [deg/s] with 3 decimals, the accelerometer [m/s^2] with 4 (its counts are ~1e-3 m/s^2), then
 * the sketch's n estimates with 3. */
static inline void tf_csv_println_imu(unsigned long us, const float g[3], const float a[3], const float *est, int n)
{
    tf_csv_print_seconds(us);
    tf_csv_print_values(g, 3, 3);
    tf_csv_print_values(a, 3, 4);
    tf_csv_println_values(est, n, 3);
}

#else

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define TF_CSV_MAX_LINE 4096
#define TF_CSV_MAX_FIELDS 64

typedef struct {
    FILE *in;
    const char *path;
    char line[TF_CSV_MAX_LINE];
    char *fields[TF_CSV_MAX_FIELDS];
    int n;   /* fields in the header line */
    int row; /* the line just read, 1-based (the header is line 1) */
} tf_csv;

/* Split a line at commas in place, ending it at the line break; returns the field count. */
static inline int tf_csv_split(char *line, char **fields)
{
    int n = 0;
    char *p = line;
    fields[n++] = p;
    for (; *p && n < TF_CSV_MAX_FIELDS; p++) {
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

/* Open the log named by the one argument and read its header line. */
static inline int tf_csv_open(tf_csv *c, int argc, char **argv, const char *usage)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s %s\n", argv[0], usage);
        return 2;
    }
    c->path = argv[1];
    c->row = 1;
    c->in = fopen(c->path, "r");
    if (!c->in) {
        perror(c->path);
        return 2;
    }
    if (!fgets(c->line, sizeof c->line, c->in)) {
        fprintf(stderr, "%s: empty file\n", c->path);
        fclose(c->in);
        return 2;
    }
    c->n = tf_csv_split(c->line, c->fields);
    return 0;
}

/* col[i] = the index of the header's column names[i]; 2 (after saying `need`) if one is missing. */
static inline int tf_csv_columns(tf_csv *c, const char *const *names, int k, int *col, const char *need)
{
    int i, j;
    for (i = 0; i < k; i++) {
        col[i] = -1;
        for (j = 0; j < c->n && col[i] < 0; j++)
            if (strcmp(c->fields[j], names[i]) == 0)
                col[i] = j;
        if (col[i] < 0) {
            fprintf(stderr, "%s: %s\n", c->path, need);
            fclose(c->in);
            return 2;
        }
    }
    return 0;
}

/* The next data row into c->fields (blank lines skipped): 1, 0 at the end, -1 for a short row. */
static inline int tf_csv_next(tf_csv *c)
{
    while (fgets(c->line, sizeof c->line, c->in)) {
        c->row++;
        if (c->line[0] == '\n' || c->line[0] == '\r')
            continue;
        if (tf_csv_split(c->line, c->fields) < c->n) {
            fprintf(stderr, "%s:%d: too few fields\n", c->path, c->row);
            return -1;
        }
        return 1;
    }
    return 0;
}

/* A field as a number; an empty field is no reading (nan). */
static inline double tf_csv_value(const char *text)
{
    char *end;
    return text[0] ? strtod(text, &end) : strtod("nan", &end);
}

#endif /* TF_CSV_SERIAL */
#endif /* TF_CSV_IO_H */
