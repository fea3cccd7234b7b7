"""The exit codes of every ``flockz`` command and process, in one place.

A leaf module (it imports nothing) so that the model's commands and the processes share it.
"""

from __future__ import annotations

from typing import Final

#: The command or the run completed.
EXIT_OK: Final = 0
#: The run failed: a process could not start, a peer never came, a file held nothing usable.
EXIT_FAILED: Final = 1
#: Bad input on the command line or in a file it names (the message names the field).
EXIT_USAGE: Final = 2
#: An agent whose sim went away: it stopped commanding and left in order.
EXIT_SIM_LOST: Final = 3
#: Stopped by SIGINT or SIGTERM, or because the launcher went away.
EXIT_INTERRUPTED: Final = 130
