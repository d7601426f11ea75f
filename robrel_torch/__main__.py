"""``python -m robrel_torch``: the ``robrel`` command."""

import sys

from .cli import main

sys.exit(main())
