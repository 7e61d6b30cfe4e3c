"""``python -m tools.compare``."""

from tools.compare.command import main

raise SystemExit(main())
