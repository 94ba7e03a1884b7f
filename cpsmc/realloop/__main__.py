"""``python -m cpsmc.realloop ROLE CONFIG.json``: one node of the real loop (the orchestrator
starts these; see :mod:`cpsmc.realloop.node`)."""

from .node import main

raise SystemExit(main())
