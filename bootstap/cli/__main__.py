"""`python -m bootstap.cli <command>` (torchrun entry)."""

from bootstap.cli import main

raise SystemExit(main())
