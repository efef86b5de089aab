"""Datasheet presets for the IMUs people put on balancing robots.

Each :class:`Datasheet` holds the figures a datasheet gives (gyro range and rate noise
density, zero-rate offset, accelerometer noise density, a typical output rate) with the
document it comes from; :func:`profile_from_datasheet` turns them into a
:class:`~tiltfusion.sensors.models.SensorProfile` for logs of gyro [deg/s] and the
accelerometer's tilt [deg] (digital parts: no voltage scale, no lag; white noise at the
typical rate with the bandwidth half of it; a constant, unknown zero-rate offset, which
the filter estimates as its drift).

The registry is :data:`tiltfusion.sensors.models.PRESETS`; another preset is one entry there
(``register_preset``). Noise densities are typical values at 25 degC; the zero-rate
offset is the datasheet's initial tolerance, the range a drift estimate must cover.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Datasheet", "DATASHEETS", "profile_from_datasheet"]


@dataclass(frozen=True)
class Datasheet:
    """The figures of one part (or pair of parts), in the datasheet's units.

    gyro_range_dps:         full scale used for the preset [deg/s] (the part's largest)
    gyro_noise_dps_rthz:    rate noise spectral density [(deg/s)/sqrt(Hz)]
    gyro_zro_dps:           initial zero-rate offset tolerance, +- [deg/s]
    acc_noise_ug_rthz:      accelerometer noise density [ug/sqrt(Hz)]
    rate_hz:                a typical output rate on a balancing robot [Hz]
    source:                 the datasheet (document number, revision)
    """

    part: str
    gyro_range_dps: float
    gyro_noise_dps_rthz: float
    gyro_zro_dps: float
    acc_noise_ug_rthz: float
    rate_hz: float
    source: str

    @property
    def gyro_noise_std_dps(self) -> float:
        """White noise of one sample at ``rate_hz`` with a bandwidth of half of it [deg/s]."""
        return self.gyro_noise_dps_rthz * math.sqrt(self.rate_hz / 2)

    @property
    def tilt_noise_std_deg(self) -> float:
        """Noise of the accelerometer's tilt near level, one sample [deg]."""
        return math.degrees(self.acc_noise_ug_rthz * 1e-6 * math.sqrt(self.rate_hz / 2))


DATASHEETS: dict[str, Datasheet] = {
    # InvenSense PS-MPU-6000A-00 rev 3.4, tables 6.1 (gyro) and 6.2 (accelerometer)
    "mpu6050": Datasheet("MPU-6050", 2000.0, 0.005, 20.0, 400.0, 200.0, "InvenSense PS-MPU-6000A-00 rev 3.4"),
    # InvenSense DS-000038 (MPU-6500) rev 1.0 / PS-MPU-9250A-01 rev 1.1: the same gyro and accelerometer
    "mpu6500": Datasheet("MPU-6500", 2000.0, 0.01, 5.0, 300.0, 200.0, "InvenSense DS-000038 rev 1.0"),
    "mpu9250": Datasheet("MPU-9250", 2000.0, 0.01, 5.0, 300.0, 200.0, "InvenSense PS-MPU-9250A-01 rev 1.1"),
    # TDK InvenSense DS-000189 (ICM-20948) rev 1.3, tables 1 and 2
    "icm20948": Datasheet("ICM-20948", 2000.0, 0.015, 5.0, 230.0, 200.0, "TDK InvenSense DS-000189 rev 1.3"),
    # Bosch BST-BMI160-DS000 rev 1.0, table 2 (gyro) and table 1 (accelerometer)
    "bmi160": Datasheet("BMI160", 2000.0, 0.007, 3.0, 180.0, 200.0, "Bosch BST-BMI160-DS000"),
    # Bosch BST-BMI270-DS000 rev 1.x, tables 1-2
    "bmi270": Datasheet("BMI270", 2000.0, 0.008, 0.5, 160.0, 200.0, "Bosch BST-BMI270-DS000"),
    # STMicroelectronics LSM6DS3 DocID026899, table 3 (high-performance mode)
    "lsm6ds3": Datasheet("LSM6DS3", 2000.0, 0.007, 10.0, 90.0, 208.0, "ST DocID026899 (LSM6DS3)"),
    # STMicroelectronics DS12140 (LSM6DSO), table 3 (high-performance mode)
    "lsm6dso": Datasheet("LSM6DSO", 2000.0, 0.0038, 1.0, 70.0, 208.0, "ST DS12140 (LSM6DSO)"),
    # Analog Devices ADXL345 rev E (noise 0.75 LSB rms at 100 Hz, 3.9 mg/LSB: about 290 ug/sqrt(Hz)) with
    # InvenSense PS-ITG-3200A-00 rev 1.4 (total rms noise 0.38 deg/s at 100 Hz: 0.03 (deg/s)/sqrt(Hz))
    "adxl345-itg3200": Datasheet("ADXL345 + ITG-3200", 2000.0, 0.03, 40.0, 290.0, 100.0,
                                 "ADI ADXL345 rev E; InvenSense PS-ITG-3200A-00 rev 1.4"),
    # Bosch BST-BNO055-DS000 rev 1.x, raw (non-fusion) mode, tables 0-1 and 0-2
    "bno055": Datasheet("BNO055 (raw)", 2000.0, 0.014, 1.0, 150.0, 100.0, "Bosch BST-BNO055-DS000"),
}


def profile_from_datasheet(name: str, ds: Datasheet):
    """The sensor profile of a datasheet (module doc)."""
    from tiltfusion.sensors.models import ADC, GyroModel, InclinometerModel, SensorProfile

    gyro = GyroModel(range_dps=ds.gyro_range_dps, resolution_dps=2 * ds.gyro_range_dps / 65536,
                     bandwidth_hz=ds.rate_hz / 2, noise_std_dps=ds.gyro_noise_std_dps,
                     drift_T_s=1e9, drift_c1_dps=0.0, drift_c2_dps=0.0)
    # the accelerometer's tilt: any angle (atan2), 16-bit at +-2 g, no lag
    incl = InclinometerModel(range_deg=180.0, resolution_deg=0.0, lag_s=0.0, noise_std_deg=ds.tilt_noise_std_deg,
                             noise_corr_s=0.0, sensitivity_law="linear")
    return SensorProfile(name=name, gyro=gyro, inclinometer=incl, adc=ADC(bits=16, ts_s=1.0 / ds.rate_hz))
