"""``python -m symheli``: the ``symheli`` command (:func:`symheli.cli.main`)."""

import sys

from .cli import main

if __name__ == "__main__":  # not when a Dask worker process (spawn) re-imports the main module
    sys.exit(main())
