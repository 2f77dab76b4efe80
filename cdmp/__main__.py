"""``python -m cdmp``: the ``cdmp`` command (see :mod:`cdmp.app.cli`)."""

import sys

from .app.cli import main

if __name__ == "__main__":
    sys.exit(main())
