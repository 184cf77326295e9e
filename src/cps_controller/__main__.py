"""``python -m cps_controller`` runs the CLI."""

import sys

from cps_controller.cli.main import main

sys.exit(main())
