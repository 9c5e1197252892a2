"""``python -m workbench.cli SUBCOMMAND ...`` = the ``workbench`` command."""
import sys

from workbench.cli import main

sys.exit(main())
