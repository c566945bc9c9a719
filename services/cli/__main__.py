"""``python -m services.cli``: the ``formation`` command."""

from services.cli import main

raise SystemExit(main())
