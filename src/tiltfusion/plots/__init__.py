"""Figures, drawn with matplotlib's Agg canvas (no pyplot), each written whole or not at all.

* :mod:`.figures` -- the paper's Figs. 6-8 and the three-panel view of ``filter --plot``;
* :mod:`.tuning` -- the Allan deviations, the drift fit and the normalised innovations.

May import: everything below it (bottom layer, sensors, estimators, io, tuning, sim). Imported
by :mod:`tiltfusion.experiments`, :mod:`tiltfusion.filtering` and the CLI.
"""
