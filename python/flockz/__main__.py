"""``python -m flockz`` is the ``flockz`` command."""

import sys

from flockz.cli.main import main

sys.exit(main())
