"""``python -m pihr.server.cli``: the ``pihr`` command."""

import sys

from pihr.server.cli import main

sys.exit(main())
