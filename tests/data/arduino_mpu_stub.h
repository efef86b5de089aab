/* A stub of the Arduino API for building tiltfusion_tilt_mpu6050.ino without the Arduino
 * core: on the PC (it prints to stdout and plays an MPU-6050 held at STUB_TILT_DEG about y
 * with a gyro bias of STUB_BIAS_DPS) and for the ATmega328P with avr-gcc (for the size
 * check: its buffers are the size of the Arduino core's, 64 + 64 bytes for Serial and
 * 5 x 32 for Wire, and its float printing is the core's algorithm). */
#ifndef ARDUINO_MPU_STUB_H
#define ARDUINO_MPU_STUB_H
#include <stdint.h>
#include <math.h>
#ifndef STUB_TILT_DEG
#define STUB_TILT_DEG 10.0
#endif
#ifndef STUB_BIAS_DPS
#define STUB_BIAS_DPS 1.5
#endif

#ifdef __AVR__
#include <avr/io.h>
static volatile uint8_t serial_rx[64], serial_tx[64], wire_buf[5][32];
static volatile uint8_t tx_head;
static void out_byte(uint8_t c)
{
    serial_tx[tx_head++ & 63] = c;
    UDR0 = c;
}
static unsigned long micros(void) { return (unsigned long)TCNT1 * 4UL; }
#else
#include <stdio.h>
static void out_byte(uint8_t c) { putchar(c); }
static unsigned long fake_us = 4294000000UL; /* micros() wraps during the run */
static unsigned long micros(void) { fake_us += 1000UL; return fake_us & 0xFFFFFFFFUL; }
#endif

struct SerialStub {
    void begin(long) {}
    void print(char c) { out_byte((uint8_t)c); }
    void print(const char *s) { while (*s) out_byte((uint8_t)*s++); }
    void print(unsigned long v)
    {
        char b[11];
        int n = 0;
        do { b[n++] = (char)('0' + v % 10); v /= 10; } while (v);
        while (n) out_byte((uint8_t)b[--n]);
    }
    void print(float x, int digits) /* Arduino's Print::printFloat */
    {
        if (x < 0.0f) { print('-'); x = -x; }
        float rounding = 0.5f;
        for (int i = 0; i < digits; ++i) rounding /= 10.0f;
        x += rounding;
        unsigned long whole = (unsigned long)x;
        float rest = x - (float)whole;
        print(whole);
        if (digits > 0) print('.');
        while (digits-- > 0) {
            rest *= 10.0f;
            unsigned int d = (unsigned int)rest;
            out_byte((uint8_t)('0' + d));
            rest -= (float)d;
        }
    }
    void println(const char *s) { print(s); out_byte('\n'); }
    void println(float v, int d) { print(v, d); out_byte('\n'); }
    void write(const uint8_t *b, unsigned n) { while (n--) out_byte(*b++); }
} Serial;

struct WireStub {
    uint8_t reg, pos, data[14];
    void begin() {}
    void setClock(unsigned long) {}
    void beginTransmission(uint8_t) { pos = 0xFF; }
    void write(uint8_t v)
    {
        if (pos == 0xFF) { reg = v; pos = 0; }
#ifdef __AVR__
        wire_buf[0][v & 31] = v;
#endif
    }
    uint8_t endTransmission(bool = true) { return 0; }
    uint8_t requestFrom(uint8_t, uint8_t n)
    {
        /* an MPU-6050 at +-4 g, +-500 deg/s, held at STUB_TILT_DEG about y */
        const double d2r = 3.14159265358979 / 180.0;
        int16_t raw[7] = {(int16_t)lround(-sin(STUB_TILT_DEG * d2r) * 8192.0), 0,
                          (int16_t)lround(cos(STUB_TILT_DEG * d2r) * 8192.0), 0, 0,
                          (int16_t)lround(STUB_BIAS_DPS * 65.5), 0};
        for (int i = 0; i < 7; i++) {
            data[2 * i] = (uint8_t)((uint16_t)raw[i] >> 8);
            data[2 * i + 1] = (uint8_t)raw[i];
        }
        pos = 0;
        return n;
    }
    int read() { return data[pos++]; }
} Wire;
#endif
