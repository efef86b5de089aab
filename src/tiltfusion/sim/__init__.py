"""Simulation: synthetic logs with their truth, a fake device, and the balancing robot.

* :mod:`.scenarios` -- the paper's static/dynamic/balance runs through the sensor models;
* :mod:`.imu` -- 6-axis IMU logs; :mod:`.pendulum` -- a swinging body and a driving robot;
* :mod:`.heldout` -- held-out logs for the self-tuning, written independently of the sensor models;
* :mod:`.logs` -- every log `tiltfusion simulate` writes, in one registry (``simulate_file``);
* :mod:`.fakedevice` -- a serial device that speaks the wire protocol;
* :mod:`.robot` -- the two-wheeled robot in closed loop (model, sensing, control, report).

May import: the bottom layer, :mod:`tiltfusion.sensors`, :mod:`tiltfusion.estimators`,
:mod:`tiltfusion.io` (they write logs and frames) and :mod:`tiltfusion.tuning` (the held-out
score). Not export, experiments, plots or the CLI.
"""
