"""The sensors: what a gyro, an inclinometer and their ADC report for a true motion.

* :mod:`.models` -- ``GyroModel``, ``InclinometerModel``, ``ADC``, the ``SensorProfile`` of one
  robot, the ``PRESETS`` and the sensors' part of a TOML profile (``load_profile``/``save_profile``);
* :mod:`.presets` -- the datasheet presets (gyro and accelerometer parts by name).

May import: :mod:`tiltfusion.errors`, :mod:`tiltfusion.files`, :mod:`tiltfusion.geometry` (the
bottom layer). Everything above (estimators, I/O, tuning, simulation, ...) may import this.
"""
