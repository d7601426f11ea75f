"""``python -m robrel_torch``: the ``robrel`` command."""

import sys

from .app.cli import main

sys.exit(main())
