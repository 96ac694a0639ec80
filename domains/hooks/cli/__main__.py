"""``python -m domains.hooks.cli ...``: the ``gam`` command without its console script."""

import sys

from domains.hooks.cli import main

sys.exit(main())
