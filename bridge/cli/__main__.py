"""``python -m bridge.cli``: the `formation` command."""
import sys

from bridge.cli import main

sys.exit(main())
