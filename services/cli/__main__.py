"""``python -m services.cli``: the ``swarm`` command."""

import sys

from services.cli import main

sys.exit(main())
