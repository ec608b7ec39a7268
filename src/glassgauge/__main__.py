"""``python -m glassgauge`` runs the command line."""

import sys

from glassgauge.cli import main

sys.exit(main())
