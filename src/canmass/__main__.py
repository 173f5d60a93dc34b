"""``python -m canmass`` runs the command-line interface."""

from canmass.cli import main

raise SystemExit(main())
