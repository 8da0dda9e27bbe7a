"""``python -m balero``: the same command line as the ``balero`` console script."""

import sys

from balero.cli import main

sys.exit(main())
