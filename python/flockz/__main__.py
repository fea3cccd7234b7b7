"""``python -m flockz`` is the ``flockz`` command."""

import sys

from flockz.cli import main

sys.exit(main())
