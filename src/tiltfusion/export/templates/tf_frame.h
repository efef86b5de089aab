/* tf_frame.h - the binary frame that `tiltfusion stream` reads (docs/stream.md), exported
 * by tiltfusion. 18 bytes, little-endian:
 *
 *   0  2  sync 0xA5 0x5A
 *   2  1  kind: TF_FRAME_UNITS (gyro deg/s, incl deg) or TF_FRAME_VOLTS (both in V)
 *   3  1  seq: a frame counter mod 256 (the host counts the gaps as dropped frames)
 *   4  4  t_us: device time [us], uint32 (micros(); its wrap is handled)
 *   8  4  gyro, float32
 *   12 4  incl, float32 (NaN: no reading)
 *   16 2  CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of bytes 2..15
 *
 * The 6-axis frame (kind TF_FRAME_IMU), 34 bytes: the same header (sync, kind, seq, t_us),
 * then gx, gy, gz [deg/s] and ax, ay, az [m/s^2] as float32 at 8..31, and the CRC of
 * bytes 2..31 at 32.
 *
 * The robot frame (kind TF_FRAME_ROBOT_WHEEL: the encoders' mean wheel angle, wheel against
 * body [rad]; TF_FRAME_ROBOT_X: the axle's travel [m]), 26 bytes: the header, then the pitch
 * rate [deg/s], ax, az [m/s^2] (NaN: no reading) and the encoder as float32 at 8..23, and the
 * CRC of bytes 2..23 at 24: what model-aided tilt reads (`tiltfusion stream --robot ...`).
 *
 * C99, no malloc, no libm; byte order is written explicitly, so any CPU will do.
 *
 * CSV lines ("t,gyro,incl", e.g. from Serial.print) have no integrity check of their own;
 * tf_csv_finish appends the optional checksum "*HH" (XOR of the line's characters) and the
 * newline, so that the host can tell a line cut short from a good one.
 */
#ifndef TF_FRAME_H
#define TF_FRAME_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define TF_FRAME_SIZE 18
#define TF_FRAME_UNITS 1
#define TF_FRAME_VOLTS 2
#define TF_FRAME_IMU 3
#define TF_FRAME_IMU_SIZE 34
#define TF_FRAME_ROBOT_WHEEL 4
#define TF_FRAME_ROBOT_X 5
#define TF_FRAME_ROBOT_SIZE 26

/* CRC-16/CCITT-FALSE of n bytes. */
uint16_t tf_frame_crc16(const uint8_t *data, unsigned n);

/* Write one frame into out[TF_FRAME_SIZE]; returns TF_FRAME_SIZE. */
unsigned tf_frame_encode(uint8_t *out, uint8_t kind, uint8_t seq, uint32_t t_us, float gyro, float incl);

/* Write one 6-axis frame (gyro g [deg/s], accelerometer a [m/s^2]) into
 * out[TF_FRAME_IMU_SIZE]; returns TF_FRAME_IMU_SIZE. */
unsigned tf_frame_encode_imu(uint8_t *out, uint8_t seq, uint32_t t_us, const float g[3], const float a[3]);

/* Write one robot frame (kind TF_FRAME_ROBOT_WHEEL or TF_FRAME_ROBOT_X) into
 * out[TF_FRAME_ROBOT_SIZE]; returns TF_FRAME_ROBOT_SIZE. */
unsigned tf_frame_encode_robot(uint8_t *out, uint8_t kind, uint8_t seq, uint32_t t_us, float gyro, float ax,
                               float az, float encoder);

/* The checksum of a CSV line: the XOR of its n characters (those before the '*'). */
uint8_t tf_csv_checksum(const char *line, unsigned n);

/* Append "*HH\n" and a NUL to the n characters of line (a buffer of size bytes);
 * returns the new length n + 4, or 0 if it does not fit (size < n + 5). */
unsigned tf_csv_finish(char *line, unsigned n, unsigned size);

#ifdef __cplusplus
}
#endif

#endif /* TF_FRAME_H */
