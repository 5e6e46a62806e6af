"""`python -m granflow.cli`: the `granflow` command."""

import sys

from granflow.cli import main

sys.exit(main())
