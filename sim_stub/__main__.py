"""`python -m sim_stub ARGS`: `gpht stub ARGS` without importing the planner commands."""

import sys

from sim_stub.cli import main

sys.exit(main())
