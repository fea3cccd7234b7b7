"""``python -m flockz.runtime ROLE [options]``: one process of a run, without the rest of the CLI.

What the launcher starts in each child, so that a child imports its own process module and the
layers below it, nothing else. ``flockz ROLE`` (the command line) takes the same options.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from flockz.exitcodes import EXIT_INTERRUPTED
from flockz.runtime import PROCESSES


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="python -m flockz.runtime")
    parser.add_argument("role", choices=sorted(PROCESSES))
    if not argv or argv[0] not in PROCESSES:
        parser.parse_args(argv[:1])  # names the choices and exits 2
    module = importlib.import_module(PROCESSES[argv[0]])
    sub = argparse.ArgumentParser(prog=f"python -m flockz.runtime {argv[0]}", description=module.DESCRIPTION)
    module.add_arguments(sub)
    try:
        return int(module.main(sub.parse_args(argv[1:])))
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
