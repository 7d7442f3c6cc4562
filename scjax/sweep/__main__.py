"""``python -m scjax.sweep``: see :mod:`scjax.sweep.cli`."""

import sys

from scjax.sweep.cli import main

sys.exit(main())
