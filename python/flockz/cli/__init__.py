"""The command line, and only that: one module per command group (see :mod:`flockz.cli.main`)."""
