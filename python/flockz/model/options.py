"""The scenario options every command and process shares: which scenario, and its overrides.

``add_scenario_options`` declares them on a parser; :func:`load_scenario` and
:func:`apply_overrides` read them back. Grids on the command line (``0:0.4:0.025``) are
:func:`parse_grid`'s.
"""

from __future__ import annotations

import argparse
import math
from decimal import Decimal
from pathlib import Path
from typing import Any

from flockz.model.scenario import Scenario, ScenarioError

SCENARIO_HELP = ("a scenario TOML file, or the name of a bundled one (" +
                 ", ".join(Scenario.builtin_names()) + ")")


def load_scenario(spec: str) -> Scenario:
    """A path to a TOML file, or the name of a bundled scenario."""
    path = Path(spec)
    if path.suffix == ".toml" or path.exists():
        return Scenario.load(path)
    return Scenario.builtin(spec)


def parse_value(text: str) -> Any:
    """A parameter value as written on the command line: bool, int, float, inf or a string."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("inf", "+inf", "infinity"):
        return math.inf
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def parse_grid(text: str) -> list[float]:
    """``0:0.4:0.025`` (inclusive, computed in decimal so 0.075 is 0.075) or ``0.1,0.2,0.3``."""
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise argparse.ArgumentTypeError(f"{text!r}: a range is START:STOP:STEP")
        start, stop, step = (Decimal(p) for p in parts)
        if step <= 0:
            raise argparse.ArgumentTypeError(f"{text!r}: STEP must be > 0")
        values = []
        v = start
        while v <= stop + step / 1000:
            values.append(float(v))
            v += step
        return values
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{text!r}: {e}") from None


def apply_overrides(sc: Scenario, args: argparse.Namespace) -> Scenario:
    """Apply --agents, --duration and every --set NAME=VALUE."""
    fields: dict[str, Any] = {}
    if getattr(args, "agents", None) is not None:
        fields["agents"] = args.agents
    if getattr(args, "duration", None) is not None:
        fields["duration"] = args.duration
    if fields:
        sc = sc.replace(**fields)
    params = parse_assignments(getattr(args, "set", None) or [])
    return sc.with_params(**params) if params else sc


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """Every ``--set NAME=VALUE`` as ``{NAME: value}`` (values by :func:`parse_value`; a name
    given twice takes its last value). The names and values are checked where they are applied."""
    params: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ScenarioError(f"--set {item!r}: write NAME=VALUE, e.g. --set g_ali=0.1")
        name, value = item.split("=", 1)
        params[name.strip()] = parse_value(value)
    return params


def add_scenario_options(p: argparse.ArgumentParser, default: str | None = "paper-sim", *,
                         seed: bool = False) -> None:
    """The scenario and its overrides (read back by :func:`load_scenario` and
    :func:`apply_overrides`), shared by every command that runs one; ``seed`` adds ``--seed``."""
    p.add_argument("scenario", nargs="?" if default else None, default=default, help=SCENARIO_HELP +
                   (f"; default {default}" if default else ""))
    p.add_argument("--agents", type=int, help="number of agents N (overrides the scenario)")
    p.add_argument("--duration", type=float, help="run length in seconds (overrides the scenario)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="override a model parameter, e.g. --set g_ali=0.1 --set arena=false "
                        "(repeatable; names as in docs/model.md section 8)")
    if seed:
        p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario the options of :func:`add_scenario_options` name, with its overrides applied;
    :class:`ScenarioError` (naming the file, field or value) for anything wrong with it."""
    try:
        return apply_overrides(load_scenario(args.scenario), args)
    except FileNotFoundError as exc:
        raise ScenarioError(f"{args.scenario}: no such scenario file ({exc.strerror})") from None
