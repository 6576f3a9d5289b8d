"""Campaigns: many independent co-simulations of the arm from one TOML spec, and a design search over them.

:mod:`~cosim.campaign.spec` reads and checks a spec (errors name the key and its line) and makes its
cases, deterministically and each with a stable id; :mod:`~cosim.campaign.store` keeps one SQLite row
per case in the campaign folder; :mod:`~cosim.campaign.worker` runs cases on an FMU pair loaded once per
worker process; :mod:`~cosim.campaign.executors` runs the missing cases in local worker processes or on
a Dask distributed cluster and commits each as it finishes; :mod:`~cosim.campaign.report` writes
cases.csv, cases.parquet, report.md and the plots; :mod:`~cosim.campaign.optimize` searches region
bounds, structure and design options with scipy's differential evolution on the same executors.

May import: the standard library, atomicio, plant_fmu, controller_fmu, control_design, cosim.master,
cosim.build, cosim.analysis; numpy, scipy, matplotlib, fmpy, pyarrow and distributed (Dask). Not
cosim.cli: the command line (:mod:`cosim.cli.sweep`) imports this package and turns its
:class:`~cosim.campaign.spec.CampaignError` into one ``error:`` line.
"""
