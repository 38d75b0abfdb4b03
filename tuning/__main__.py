"""``python -m tuning``: the ``elppc`` command line (``tuning.cli.main``)."""

import sys

from .cli import main

sys.exit(main())
