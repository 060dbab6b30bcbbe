"""The cross-hardware transfer benchmark: ``bullet-transfer bench SUITE`` (docs/bench.md).

``suite.py`` (the versioned YAML of grids, scenarios and methods, validated on load),
``split.py`` (interpolation or extrapolation relative to a grid), ``jobs.py`` (one pretraining
or one method on one robot, in any worker), ``runner.py`` (the job graph on the sweep backends,
resumable), ``results.py`` (table, CIs, IQM and profiles) and ``report.py`` (summary.csv/.json,
figures, index.html).
"""
