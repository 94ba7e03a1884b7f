"""``python -m cpsmc``: the same as the ``cpsmc`` command."""

import sys

from .cli.main import main

sys.exit(main())
