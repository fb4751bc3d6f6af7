"""``python -m elgain_opt`` runs the ``elgain`` command line."""

import sys

from .cli import main

sys.exit(main())
