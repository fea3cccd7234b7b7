"""``python -m flockz.experiments <name> [--quick] [--out DIR] ...`` (see flockz.experiments)."""

from flockz.experiments import main

raise SystemExit(main())
