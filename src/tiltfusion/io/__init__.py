"""Input and output: every file and byte stream tiltfusion reads or writes.

* :mod:`.logs` -- the single-axis CSV logs (windowed reading, value limits, ``CsvWriter``);
* :mod:`.imu_logs` -- the 6-axis IMU logs (axes, units, the accelerometer's tilt of a row);
* :mod:`.robot_profile` -- the whole TOML profile of a robot: sensors, [filter], [matched], provenance;
* :mod:`.robot_logs` -- a robot's logs with wheel encoders (what model-aided tilt reads);
* :mod:`.protocol` -- the wire protocol of a device (CSV and binary frames; :mod:`.frames` their types);
* :mod:`.stream` -- the live serial stream and its filter loop; :mod:`.liveview` -- the browser view;
* :mod:`.outputs` -- the output-path safety checks every command runs first; :mod:`.progress` -- progress bars.

May import: the bottom layer (errors, files, geometry), :mod:`tiltfusion.sensors`,
:mod:`tiltfusion.estimators`, and :mod:`tiltfusion.filtering` (the live 6-axis stream shares its
columns and premise check). Not tuning, simulation, export, plots or the CLI.
"""
