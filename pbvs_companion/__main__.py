"""``python -m pbvs_companion`` runs the CLI."""

from __future__ import annotations

from pbvs_companion.cli import main

# Importing this module (a tool, multiprocessing's spawn) must not run the CLI.
if __name__ == "__main__":
    raise SystemExit(main())
