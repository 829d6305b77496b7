"""``python -m hetcad``: the same as the ``hetcad`` console script."""

import sys

from hetcad.cli import main

sys.exit(main())
