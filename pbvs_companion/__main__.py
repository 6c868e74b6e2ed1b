"""``python -m pbvs_companion`` runs the CLI."""

from __future__ import annotations

from pbvs_companion.cli import main

raise SystemExit(main())
