"""``python -m qpmp``: the ``qpmp`` command."""

import sys

from qpmp.cli import main

sys.exit(main())
