"""The report of a run folder: index.html, figures/*.png, summary.json and summary.csv
(``build.build_report``), drawn from the run's artifacts alone."""
