"""``sextant eval``: BOP-format datasets, pose-error scoring (BOP 2019 and classic), reports.

Modules: ``ply`` and ``bop_io`` (reading datasets and results CSVs), ``render_depth`` (CPU depth
renderer for VSD), ``matching`` and ``scoring`` (BOP 2019 rules), ``report`` (tables, JSON, curves),
``runner`` (calls an estimator over a dataset), ``cli`` (the subcommand).
"""
