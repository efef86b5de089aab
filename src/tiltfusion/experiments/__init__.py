"""Experiments: the paper's reproduction and the BROAD benchmark.

* :mod:`.reproduce` -- the paper's static and dynamic experiments (Figs. 6-8) and their verdicts;
* :mod:`.broad` -- tiltfusion beside its peers on the BROAD trials; :mod:`.broad_latency` -- the
  IMU's latency fitted on BROAD trials (leave-one-out).

May import: everything below it and :mod:`tiltfusion.plots`. Nothing imports it but the CLI.
"""
