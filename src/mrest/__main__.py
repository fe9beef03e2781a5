"""``python -m mrest`` runs the console script."""

import sys

from mrest.cli import main

sys.exit(main())
