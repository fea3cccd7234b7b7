"""The paper's campaigns, one module per experiment, and the registry that runs them.

``run_experiment(name, out_dir, quick, **options)`` runs one and returns the files it wrote
(``flockz experiment <name>`` calls it after ``add_arguments(name, parser)``); each writes into
``<out_dir>/<name>/`` (default ``out/experiments``), where ``report`` finds it. The experiments:
``phase-diagram`` (figure 2, supplementary figure 1), ``transect`` (figure 3 B/D/F), ``tau``
(how far the calibrated vehicle moves the transition), ``ramp`` (figure 4), ``switching``
(figure 5), ``intruder`` (figures 6-8), ``sim-to-real`` (figure 3 A/C/E against B/D/F),
``sensitivity`` (which parameters decide the claims), ``finite-size`` (the transition
against N, 10 ... 320), ``report`` (REPRODUCTION.md) and ``all`` (every campaign but the
two long ones, sensitivity and finite-size, then the report).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

from flockz.cluster import ClusterError, add_cluster_arguments, on_cluster
from flockz.exitcodes import EXIT_FAILED, EXIT_OK
from flockz.experiments import (
    finite_size,
    intruder,
    phase_diagram,
    ramp,
    report,
    sensitivity,
    sim_to_real,
    switching,
    tau,
    transect,
)
from flockz.experiments._common import CAMPAIGN_AXES, DEFAULT_ROOT, ON_A_VARIANT, Context
from flockz.model.options import parse_assignments
from flockz.model.scenario import PRESETS, Scenario

#: Experiment name -> module with ``DESCRIPTION``, ``run(ctx, **options)`` and optionally
#: ``add_arguments(parser)``. In the order "all" runs them (the report last).
EXPERIMENTS: dict[str, ModuleType] = {
    "phase-diagram": phase_diagram,
    "transect": transect,
    "tau": tau,
    "ramp": ramp,
    "switching": switching,
    "intruder": intruder,
    "sim-to-real": sim_to_real,
    "sensitivity": sensitivity,
    "finite-size": finite_size,
    "report": report,
}
#: The campaigns that compare on paper-sim itself and take neither ``--preset`` nor ``--set``.
PAPER_SIM_ONLY: frozenset[str] = frozenset({"tau", "sim-to-real"})
#: Experiments ``all`` does not run: the sensitivity analysis takes about half an hour and the
#: finite-size campaign about an hour on a 2-core machine (run each on its own, then ``report``).
NOT_IN_ALL: frozenset[str] = frozenset({"sensitivity", "finite-size"})

__all__ = ["DEFAULT_ROOT", "EXPERIMENTS", "ON_A_VARIANT", "add_arguments", "main", "names", "run_experiment"]


def names() -> list[str]:
    """Every name ``run_experiment`` accepts (the experiments, then ``all``)."""
    return [*EXPERIMENTS, "all"]


def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    """Add the options of experiment ``name`` (beyond the common ones) to ``parser``.

    The common options are added by :func:`add_common_arguments`; the CLI may add them itself.
    """
    mods = ([m for n, m in EXPERIMENTS.items() if n not in NOT_IN_ALL] if name == "all"
            else [_module(name)])
    seen: set[str] = set()
    for mod in mods:
        hook = getattr(mod, "add_arguments", None)
        if hook is None:
            continue
        # "all" merges the options of every experiment; a name used by two is added once.
        sub = argparse.ArgumentParser(add_help=False)
        hook(sub)
        for action in sub._actions:
            if action.dest in seen:
                continue
            seen.add(action.dest)
            parser._add_action(action)


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """``--quick``, ``--out``, ``--agents``, ``--seeds``, ``--arena/--no-arena``, ``--cluster``."""
    parser.add_argument("--quick", action="store_true",
                        help="fewer runs, shorter: a smoke test (what the test suite runs)")
    parser.add_argument("--out", type=Path, default=DEFAULT_ROOT,
                        help="root directory of the experiments' outputs (default %(default)s)")
    parser.add_argument("--agents", type=int, default=None, help="swarm size N")
    parser.add_argument("--seeds", type=int, default=None,
                        help="runs per condition: seeds 0..S-1 (default: the paper's count)")
    parser.add_argument("--preset", default=None, choices=sorted(PRESETS),
                        help="parameter preset of the campaign (default paper-sim, the authors' "
                             "configuration; the report reads a second preset's data from "
                             "OUT/<preset>/)")
    parser.add_argument("--set", action="append", dest="changes", metavar="NAME=VALUE",
                        default=None,
                        help="change a model parameter from the preset for the whole campaign, "
                             "e.g. --set l_ali=3.33 (repeatable; not the gains or the arena, "
                             "which the campaigns choose; only " + ", ".join(sorted(ON_A_VARIANT))
                             + "); write it to its own --out, the report puts its verdicts "
                             "beside paper-sim's with --beside")
    parser.add_argument("--arena", action=argparse.BooleanOptionalAction, default=None,
                        help="fly inside the 50-m arena (default: as the paper did for this "
                             "experiment)")
    add_cluster_arguments(parser)


def _module(name: str) -> ModuleType:
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ValueError(f"unknown experiment {name!r}; known: {', '.join(names())}") from None


def run_experiment(name: str, out_dir: str | Path = DEFAULT_ROOT, quick: bool = False, *,
                   agents: int | None = None, seeds: int | None = None,
                   arena: bool | None = None, progress: bool = True, preset: str | None = None,
                   changes: Mapping[str, Any] | Sequence[str] | None = None,
                   argv: Sequence[str] | None = None, cluster: str | None = None,
                   cluster_timeout: float = 10.0, **options: Any) -> list[Path]:
    """Run experiment ``name`` into ``<out_dir>/<name>/`` and return the files it wrote.

    ``agents``, ``seeds`` (a count: seeds 0..S-1) and ``arena`` override the experiment's
    defaults (None: as the paper did); ``options`` are the experiment's own (see
    :func:`add_arguments`; dashes in option names become underscores). ``argv`` is the command
    line recorded in meta.json (default ``sys.argv``). ``preset`` is the parameter preset the
    campaigns run (default paper-sim); ``changes`` (``{name: value}``, or ``NAME=VALUE`` texts)
    changes parameters from it for the whole campaign (:meth:`Context.rebase`), only in the
    campaigns of :data:`ON_A_VARIANT`; a bad name or value is a :class:`ValueError` that names
    it, before anything runs. ``cluster`` (a Dask scheduler address) runs every sweep
    there (``flockz.cluster``; the same bits). ``all`` runs every experiment in order but those
    of :data:`NOT_IN_ALL`, then the report, forwarding to each only the options it accepts; on
    another preset or with changes it runs only the campaigns of :data:`ON_A_VARIANT` (the
    report is paper-sim's, with the variant beside it).
    """
    wanted = _changes(changes, preset)
    if wanted and name not in ON_A_VARIANT | {"all"}:
        raise ValueError(f"--set: {name} does not run with changed parameters; only "
                         + ", ".join(sorted(ON_A_VARIANT)) + " do")
    if preset not in (None, "paper-sim") and name in PAPER_SIM_ONLY:
        raise ValueError(f"--preset {preset}: {name} compares on paper-sim itself; only "
                         + ", ".join(sorted(ON_A_VARIANT)) + " and sensitivity take a preset")
    if cluster is not None:
        with on_cluster(cluster, timeout=cluster_timeout, announce=progress) as runner:
            assert runner is not None
            return run_experiment(name, out_dir, quick, agents=agents, seeds=seeds, arena=arena,
                                  progress=progress, preset=preset, changes=wanted, argv=argv,
                                  where=runner.describe(), **options)
    root = Path(out_dir)
    where = str(options.pop("where", "this process"))
    if name == "all":
        files: list[Path] = []
        variant = wanted or preset not in (None, "paper-sim")
        for sub in (n for n in EXPERIMENTS if n not in NOT_IN_ALL):
            if variant and sub not in ON_A_VARIANT:
                continue
            files += run_experiment(sub, root, quick, agents=agents, seeds=seeds, arena=arena,
                                    progress=progress, argv=argv, preset=preset, changes=wanted,
                                    where=where, **_accepted(sub, options))
        return files
    mod = _module(name)
    ctx = Context(name=name, out=root / name, quick=quick, progress=progress,
                  argv=list(sys.argv if argv is None else argv), preset=preset or "paper-sim",
                  changes=wanted, where=where)
    mod.run(ctx, agents=agents, seeds=seeds, arena=arena, **options)
    return ctx.files


def _changes(changes: Mapping[str, Any] | Sequence[str] | None, preset: str | None
             ) -> dict[str, Any]:
    """The campaign's parameter changes as ``{name: value}``, checked on the preset: an unknown
    name or a value out of its range is a ScenarioError (a ValueError) that names it."""
    if not changes:
        return {}
    wanted = (dict(changes) if isinstance(changes, Mapping)
              else parse_assignments([str(c) for c in changes]))
    bad = sorted(CAMPAIGN_AXES & set(wanted))
    if bad:
        raise ValueError(f"--set {bad[0]}: the campaigns choose {', '.join(sorted(CAMPAIGN_AXES))} "
                         "themselves (their grids and --arena); --set may change any other "
                         "parameter")
    Scenario.from_preset(preset or "paper-sim").with_params(**wanted)
    return wanted


def _accepted(name: str, options: dict[str, Any]) -> dict[str, Any]:
    hook = getattr(EXPERIMENTS[name], "add_arguments", None)
    if hook is None:
        return {}
    sub = argparse.ArgumentParser(add_help=False)
    hook(sub)
    dests = {a.dest for a in sub._actions}
    return {k: v for k, v in options.items() if k in dests}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m flockz.experiments <name> [options]``: the same as ``flockz experiment``."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="python -m flockz.experiments",
                                     description="Run one of the paper's campaigns.")
    parser.add_argument("name", choices=names())
    pre, _ = parser.parse_known_args(args_list[:1] or ["--help"])
    add_common_arguments(parser)
    add_arguments(pre.name, parser)
    args = vars(parser.parse_args(args_list))
    name = args.pop("name")
    out = args.pop("out")
    quick = args.pop("quick")
    try:
        files = run_experiment(name, out, quick, argv=["flockz", "experiment", *args_list],
                               **{k: v for k, v in args.items() if v is not None or k in
                                  ("agents", "seeds", "arena")})
    except ClusterError as e:
        print(f"flockz experiment {name}: {e}", file=sys.stderr)
        return EXIT_FAILED
    for f in files:
        print(f)
    return EXIT_OK
