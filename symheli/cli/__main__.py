"""``python -m symheli.cli``: the ``symheli`` command."""

import sys

from . import main

sys.exit(main())
