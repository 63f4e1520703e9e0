"""`python -m smog_planner.experiments COMMAND ...`: the experiments' command line (run.py)."""
import sys

from .run import main

sys.exit(main())
