"""``python -m symheli``: the ``symheli`` command (:func:`symheli.cli.main`)."""

import sys

from .cli import main

sys.exit(main())
