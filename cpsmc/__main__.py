"""``python -m cpsmc``: the same as the ``cpsmc`` command."""

import sys

from .cli import main

sys.exit(main())
