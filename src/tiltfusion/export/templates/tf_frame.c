/* tf_frame.c - the binary frame of `tiltfusion stream`; see tf_frame.h. */
#include "tf_frame.h"

uint16_t tf_frame_crc16(const uint8_t *data, unsigned n)
{
    uint16_t crc = 0xFFFF;
    unsigned i;
    int b;
    for (i = 0; i < n; i++) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (b = 0; b < 8; b++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

static void put_u32(uint8_t *out, uint32_t v)
{
    out[0] = (uint8_t)v;
    out[1] = (uint8_t)(v >> 8);
    out[2] = (uint8_t)(v >> 16);
    out[3] = (uint8_t)(v >> 24);
}

static void put_f32(uint8_t *out, float x)
{
    union { float f; uint32_t u; } v;  /* IEEE single: its bits, written little-endian */
    v.f = x;
    put_u32(out, v.u);
}

/* the bytes every frame starts with: sync, kind, seq, t_us */
static void put_head(uint8_t *out, uint8_t kind, uint8_t seq, uint32_t t_us)
{
    out[0] = 0xA5;
    out[1] = 0x5A;
    out[2] = kind;
    out[3] = seq;
    put_u32(out + 4, t_us);
}

/* the CRC of a frame of `size` bytes (over bytes 2..size-3), in its last two; returns size */
static unsigned put_crc(uint8_t *out, unsigned size)
{
    uint16_t crc = tf_frame_crc16(out + 2, size - 4);
    out[size - 2] = (uint8_t)crc;
    out[size - 1] = (uint8_t)(crc >> 8);
    return size;
}

unsigned tf_frame_encode(uint8_t *out, uint8_t kind, uint8_t seq, uint32_t t_us, float gyro, float incl)
{
    put_head(out, kind, seq, t_us);
    put_f32(out + 8, gyro);
    put_f32(out + 12, incl);
    return put_crc(out, TF_FRAME_SIZE);
}

unsigned tf_frame_encode_imu(uint8_t *out, uint8_t seq, uint32_t t_us, const float g[3], const float a[3])
{
    unsigned i;
    put_head(out, TF_FRAME_IMU, seq, t_us);
    for (i = 0; i < 3; i++) {
        put_f32(out + 8 + 4 * i, g[i]);
        put_f32(out + 20 + 4 * i, a[i]);
    }
    return put_crc(out, TF_FRAME_IMU_SIZE);
}

unsigned tf_frame_encode_robot(uint8_t *out, uint8_t kind, uint8_t seq, uint32_t t_us, float gyro, float ax,
                               float az, float encoder)
{
    put_head(out, kind, seq, t_us);
    put_f32(out + 8, gyro);
    put_f32(out + 12, ax);
    put_f32(out + 16, az);
    put_f32(out + 20, encoder);
    return put_crc(out, TF_FRAME_ROBOT_SIZE);
}

uint8_t tf_csv_checksum(const char *line, unsigned n)
{
    uint8_t x = 0;
    unsigned i;
    for (i = 0; i < n; i++)
        x ^= (uint8_t)line[i];
    return x;
}

unsigned tf_csv_finish(char *line, unsigned n, unsigned size)
{
    static const char hex[] = "0123456789ABCDEF";
    uint8_t x;
    if (size < n + 5)
        return 0;
    x = tf_csv_checksum(line, n);
    line[n] = '*';
    line[n + 1] = hex[x >> 4];
    line[n + 2] = hex[x & 15];
    line[n + 3] = '\n';
    line[n + 4] = '\0';
    return n + 4;
}
