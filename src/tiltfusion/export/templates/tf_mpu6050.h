/* tf_mpu6050.h - the MPU-6050 over I2C (Arduino's Wire) for the exported sketches, written once.
 * Exported by tiltfusion ${version}; header only (static inline), no malloc.
 *
 *   tf_mpu6050_begin()        setup(): Wire at 400 kHz, the sensor woken, +-500 deg/s, +-4 g, 44 Hz low-pass
 *   tf_mpu6050_read(g, a)     gyro [deg/s] into g[0..2], accelerometer [m/s^2] into a[0..2], on the
 *                             sensor's own axes; 0 when the read failed
 *
 * The address is 0x68 (AD0 low): define TF_MPU6050_ADDR 0x69 before including it for AD0 high.
 * For another IMU, replace these two calls in the sketch with its driver, in the same units.
 */
#ifndef TF_MPU6050_H
#define TF_MPU6050_H

#include <Wire.h>

#ifndef TF_MPU6050_ADDR
#define TF_MPU6050_ADDR 0x68
#endif

#define TF_GRAVITY_MPS2 ${gravity}  /* standard gravity [m/s^2]: the sensor's g (tiltfusion.geometry) */

static const float TF_MPU6050_DPS_PER_COUNT = 1.0f / 65.5f;         /* FS_SEL = 1: +-500 deg/s */
static const float TF_MPU6050_MPS2_PER_COUNT = TF_GRAVITY_MPS2 / 8192.0f;  /* AFS_SEL = 1: +-4 g */

static inline void tf_mpu6050_write(uint8_t reg, uint8_t value)
{
    Wire.beginTransmission((uint8_t)TF_MPU6050_ADDR);
    Wire.write(reg);
    Wire.write(value);
    Wire.endTransmission();
}

static inline void tf_mpu6050_begin(void)
{
    Wire.begin();
    Wire.setClock(400000UL);        /* fast mode: the 14-byte read takes ~0.4 ms */
    tf_mpu6050_write(0x6B, 0x01);   /* PWR_MGMT_1: wake up, clock from the x gyro (steadier than the internal one) */
    tf_mpu6050_write(0x1A, 0x03);   /* CONFIG: digital low-pass at 44 Hz */
    tf_mpu6050_write(0x1B, 0x08);   /* GYRO_CONFIG: +-500 deg/s */
    tf_mpu6050_write(0x1C, 0x08);   /* ACCEL_CONFIG: +-4 g */
}

static inline int tf_mpu6050_read(float g[3], float a[3])
{
    uint8_t i;
    Wire.beginTransmission((uint8_t)TF_MPU6050_ADDR);
    Wire.write((uint8_t)0x3B);  /* ACCEL_XOUT_H: ax, ay, az, temperature, gx, gy, gz, big-endian */
    if (Wire.endTransmission(false) != 0)
        return 0;
    if (Wire.requestFrom((uint8_t)TF_MPU6050_ADDR, (uint8_t)14) != 14)
        return 0;
    for (i = 0; i < 7; i++) {
        int hi = Wire.read();   /* two statements: the order of the reads matters */
        int lo = Wire.read();
        int16_t raw = (int16_t)((hi << 8) | lo);
        if (i < 3)
            a[i] = raw * TF_MPU6050_MPS2_PER_COUNT;
        else if (i > 3)  /* (i == 3: the temperature) */
            g[i - 4] = raw * TF_MPU6050_DPS_PER_COUNT;
    }
    return 1;
}

#endif /* TF_MPU6050_H */
