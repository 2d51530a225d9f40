"""``python -m teledex_rt.cli``: the ``teledex-rt`` command."""

import sys

from . import main

sys.exit(main())
