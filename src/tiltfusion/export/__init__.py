"""The C export: the tuned filters as dependency-free C99 for a microcontroller.

* :mod:`.c` -- ``export_c`` and the registry of exportable filters (``FILTERS``);
* :mod:`.codegen` -- the translator of a filter step's Python source to C (and ``c_float``, the
  one float32 literal writer); :mod:`.model_aided` -- the model-aided filter's C values;
* :mod:`.firmware` -- ``export_firmware(ExportRequest)``: which filters ``tiltfusion export-c``
  exports, with the values of the profile's tables and the settings given;
* ``templates/`` -- the C sources, headers and Arduino examples (package data; ``tf_csv_io.h``
  holds what the programs share: the CSV reading and printing, the sketches' serial set-up and
  fixed-rate loop; ``tf_mpu6050.h`` the MPU-6050 read of both MPU-6050 sketches;
  ``tf_log_single.c`` is both single-axis log programs).

May import: everything below it (bottom layer, sensors, estimators, io, tuning, sim). Nothing
imports it but the CLI.
"""
