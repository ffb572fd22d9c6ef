"""`python -m planner.cli`: the `gpht` command."""

import sys

from planner.cli import main

sys.exit(main())
