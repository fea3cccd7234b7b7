"""The OS processes of a distributed run and their supervisor.

Every process (agent, sim, recorder, router, replay, live) is a small class on the shared process core
(:mod:`flockz.runtime.process`); :mod:`flockz.runtime.launcher` starts and watches a local swarm.
``python -m flockz.runtime ROLE ...`` starts one process without loading the rest of the CLI.
"""

#: The processes of a run: role (the command's name) -> module. Each module has ``HELP``,
#: ``DESCRIPTION``, ``add_arguments(parser)`` and ``main(args) -> exit code``.
PROCESSES: dict[str, str] = {
    "agent": "flockz.runtime.agent",
    "sim-node": "flockz.runtime.sim",
    "record": "flockz.runtime.recorder",
    "replay": "flockz.runtime.replay",
    "router": "flockz.runtime.router",
    "live": "flockz.runtime.live",
}
