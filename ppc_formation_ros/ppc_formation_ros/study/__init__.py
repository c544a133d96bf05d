"""The Monte Carlo study of wrong-shape convergence (docs/monte_carlo.md).

- runner.py  the plan, the Dask tasks and the resumable results.csv
- report.py  results.csv -> docs/monte_carlo.md and its plot

One run's draw, simulation and outcome class are pure and live in core/study.py.
"""
