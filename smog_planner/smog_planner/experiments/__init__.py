"""The experiments: the paper's Table II, Fig. 3 and Fig. 4, the hard settings, the
ablations and the paired planner benchmark, one command each (`python -m
smog_planner.experiments COMMAND`, run.py): their settings and methods (config.py), the
report they write (report.py) and the job runner that runs them locally or on Ray, resuming
what an interrupted run left (sweep.py)."""
