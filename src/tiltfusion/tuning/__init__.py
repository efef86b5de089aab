"""Calibration and tuning: from logs to sensor models and filter parameters.

* :mod:`.calibrate` -- the sensors' noise and offsets from a static log (Allan deviation);
* :mod:`.selftune` -- the self-tuning of ``q_angle``, ``q_drift``, ``r`` on a normal run (the
  innovation likelihood, the identified sensor-error model, the confidence intervals);
* :mod:`.expected_error` -- the expected angle error of a filter under a sensor-error model;
* :mod:`.matched_fit` -- the model-matched filter fitted after a tuning.

* :mod:`.tune3d` -- the 3-D tilt filter's parameters from a 6-axis log;
* :mod:`.policy` -- what the commands decide: which tuning applies, self-tuning before
  `filter`, the model-matched or the 2-state filter, the profiles `tune` and `calibrate` write.

May import: the bottom layer, :mod:`tiltfusion.sensors`, :mod:`tiltfusion.estimators`,
:mod:`tiltfusion.io` (6-axis logs, profiles). Not simulation, export, plots or the CLI.
"""
