"""``python -m twinrotor``: the same as the ``twinrotor`` command."""

import sys

from twinrotor.cli import main

sys.exit(main())
