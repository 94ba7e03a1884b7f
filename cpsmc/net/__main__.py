"""``python -m cpsmc.net ROLE CONFIG.json``: one node of the real loop (the orchestrator
starts these; see :mod:`cpsmc.net.node`)."""

from .node import main

raise SystemExit(main())
