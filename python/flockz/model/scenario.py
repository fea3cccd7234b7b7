"""Scenarios: what to simulate, checked completely before the engine sees it.

A scenario is a preset plus the changes of one run: swarm size, duration, recording rate,
parameter overrides, a schedule of parameter changes (the paper's gain ramp and switching) and an
optional intruder. This module owns the parameter table (name, type, default, allowed range,
unit, meaning), validates scenarios against it, reads and writes their TOML, and writes the JSON
the Rust engine reads. Every failure is a :class:`ScenarioError` naming the file, the field's path,
the bad value and what is allowed. The file format, the duration rule and the cross-field rules
are in docs/model.md, "Scenario files".
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import numbers
import os
import re
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from decimal import ROUND_CEILING, ROUND_FLOOR, Decimal, localcontext
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any, Final, NamedTuple, TypeAlias

__all__ = [
    "CROSS_RULES",
    "DEFAULTS",
    "GROUPS",
    "PARAMETERS",
    "PRESETS",
    "CrossRule",
    "Issue",
    "IntruderPlan",
    "Param",
    "ParamValue",
    "Scenario",
    "ScenarioError",
    "ScheduleEvent",
    "format_parameter_table",
    "preset_params",
]

ParamValue: TypeAlias = float | int | bool | str

#: Upper bound on the number of schedule events, explicit and generated, so that a ramp with a
#: tiny `every` cannot exhaust memory before it is rejected.
MAX_EVENTS: Final = 100_000
#: Relative tolerance for "an integer multiple of" (dt_c of h, t_share of dt_c, duration of dt_c).
MULTIPLE_RTOL: Final = 1e-9
#: Minimum initial spacing of agents (docs/model.md section 6, "at least 1.5 m apart").
INIT_SPACING: Final = 1.5
#: Largest area fraction covered by the exclusion discs of the initial positions. Random sequential
#: placement jams at about 0.547; rejection sampling slows down without bound as it nears that, so
#: the check keeps clear of it.
INIT_PACKING: Final = 0.5

#: Problems listed in an error message; all of them stay in ScenarioError.issues.
_MAX_SHOWN: Final = 20

_NAME_RE: Final = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")


# --------------------------------------------------------------------------------------------------
# Errors


class Issue(NamedTuple):
    """One problem: where it is (a field path, "" for the whole document) and what is wrong."""

    path: str
    message: str


class ScenarioError(ValueError):
    """A scenario that cannot be run; `issues` lists every problem found, `source` the file."""

    def __init__(self, issues: Sequence[Issue] | str, source: str | None = None) -> None:
        if isinstance(issues, str):
            issues = (Issue("", issues),)
        self.issues: tuple[Issue, ...] = tuple(issues)
        self.source = source
        super().__init__(self._render())

    @property
    def path(self) -> str:
        """The field path of the first problem."""
        return self.issues[0].path if self.issues else ""

    def _render(self) -> str:
        def line(issue: Issue) -> str:
            return f"{issue.path}: {issue.message}" if issue.path else issue.message

        prefix = f"{self.source}: " if self.source else ""
        if len(self.issues) == 1:
            return prefix + line(self.issues[0])
        shown = self.issues[:_MAX_SHOWN]
        body = "\n".join("  " + line(issue) for issue in shown)
        more = len(self.issues) - len(shown)
        tail = f"\n  ... and {more} more (see .issues)" if more else ""
        return f"{prefix}{len(self.issues)} problems:\n{body}{tail}"

    def __reduce__(self) -> tuple[Any, ...]:
        # The default would rebuild from the rendered message and lose the structured issues.
        return (type(self), (self.issues, self.source))


class _Bad(Exception):
    """A value failed a check; the message has no path, the caller knows where it was."""


def _show(value: object) -> str:
    """The value as a user wrote it, short enough for one line of an error message."""
    try:
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, float) and not math.isfinite(value):
            text = "nan" if math.isnan(value) else "inf" if value > 0 else "-inf"
        elif isinstance(value, (int, float, str)):
            text = repr(value)
        else:
            text = f"{type(value).__name__} {value!r}"
    except Exception:  # a hostile __repr__ or a huge int must not hide the error itself
        text = f"a {type(value).__name__}"
    return text if len(text) <= 80 else text[:77] + "..."


def _num(x: float) -> str:
    """A bound in a range: integers without a trailing .0, inf as TOML writes it."""
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(float(x))


def _suggest(word: object, choices: Iterable[str]) -> str:
    """ "; did you mean 'x'?" for the closest choice, or "" when nothing is close."""
    if not isinstance(word, str):
        return ""
    pool = list(choices)
    lowered = {c.lower(): c for c in pool}
    found = difflib.get_close_matches(word.lower(), list(lowered), n=1, cutoff=0.6)
    return f"; did you mean {lowered[found[0]]!r}?" if found else ""


# --------------------------------------------------------------------------------------------------
# The parameter table


@dataclass(frozen=True)
class Param:
    """One model parameter (or scenario field): its type, default, allowed values and meaning.

    For numbers the allowed set is the interval between `lo` and `hi`, each end open or closed;
    `allow_inf` admits +inf where it means "unlimited". For strings it is `choices`.
    """

    name: str
    group: str
    type: type
    default: ParamValue
    unit: str
    description: str
    symbol: str = ""
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    allow_inf: bool = False
    choices: tuple[str, ...] = ()
    #: Whether a schedule may change it during a run (some float parameters; see _SCHEDULABLE).
    schedulable: bool = False
    range_label: str = ""

    def range_text(self) -> str:
        """What is allowed, in words: "[0, 10] rad/s", "one of 'a', 'b'", "true or false"."""
        if self.type is bool:
            return "true or false"
        if self.type is str:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.range_label:
            text = self.range_label
        else:
            left = "(" if self.lo_open else "["
            right = ")" if self.hi_open else "]"
            text = f"{left}{_num(self.lo)}, {_num(self.hi)}{right}"
        if self.type is int:
            text = "an integer in " + text
        return f"{text} {self.unit}" if self.unit else text

    def contains(self, x: float) -> bool:
        """Whether the number lies in the allowed interval."""
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return above and below

    def check(self, value: object) -> ParamValue:
        """The value converted to this parameter's type, or _Bad saying what is wrong."""
        allowed = f"allowed {self.range_text()}"
        if self.type is bool:
            if not isinstance(value, bool):
                raise _Bad(f"expected true or false, got {_show(value)}")
            return value
        if self.type is str:
            if not isinstance(value, str):
                raise _Bad(f"expected a string, got {_show(value)}; {allowed}")
            if value not in self.choices:
                hint = _suggest(value, self.choices)
                raise _Bad(f"{_show(value)} is not allowed for {self.name}: {allowed}{hint}")
            return value
        if self.type is int:
            number: float = _as_int(value, allowed)
        else:
            number = _as_float(value, allowed)
            if math.isinf(number) and not self.allow_inf:
                raise _Bad(f"{_show(number)} is not allowed for {self.name}: {allowed}")
        if not self.contains(number):
            raise _Bad(f"{_show(number)} is out of range for {self.name}: {allowed}")
        return number


def _as_float(value: object, allowed: str) -> float:
    # bool is an int subclass in Python, but `g_ali = true` is a mistake, never a number.
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _Bad(f"expected a number, got {_show(value)}; {allowed}")
    try:
        number = float(value)
    except (ArithmeticError, ValueError, TypeError):
        raise _Bad(f"{_show(value)} is too large to be a float; {allowed}") from None
    if math.isnan(number):
        raise _Bad(f"nan is not a number; {allowed}")
    return number


def _as_int(value: object, allowed: str) -> int:
    if isinstance(value, bool):
        raise _Bad(f"expected an integer, got {_show(value)}; {allowed}")
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, float) and value.is_integer():
        raise _Bad(f"expected an integer, got float {_show(value)} (write it without a decimal "
                   f"point); {allowed}")
    raise _Bad(f"expected an integer, got {_show(value)}; {allowed}")


# The float parameters a schedule may change during a run: exactly those the engine can set
# mid-run (`Params::SCHEDULABLE` in crates/flock_core/src/params.rs). The others are fixed for a
# run: the tick structure (dt_c, h, t_share), what the engine derives once (speed and climb limits,
# the arena, the vehicle, wind, the link model), the initial disc and the metric settings.
_SCHEDULABLE: Final = frozenset({
    "g_ali", "a_ali", "d0_ali", "l_ali", "g_att", "a_att", "d0_att", "l_att", "g_acc", "d0_v",
    "l_acc", "v0", "g_z", "d0_z", "g_w", "g_zw", "z_alt", "g_perp", "g_par", "g_nav",
    "phi_target", "g_rep", "g_zi", "n_phi", "n_v", "n_z", "p_loss", "l0", "jitter",
})

_GAIN = {"lo": 0.0, "hi": 10.0}  # gains are intensities: >= 0, and beyond 10 commands saturate
_LENGTH = {"lo": 0.0, "hi": 1000.0, "lo_open": True}  # interaction lengths, m
_FAR = {"lo": 0.0, "hi": 1e5, "lo_open": True}  # arena and intruder distances, m
_ALTITUDE = {"lo": 0.0, "hi": 1e4}  # altitudes above the ground, m
_SPEED = {"lo": 0.0, "hi": 100.0}  # m/s
_STD = {"lo": 0.0, "hi": 100.0}  # noise standard deviations
_PROB = {"lo": 0.0, "hi": 1.0}  # probabilities
_SHAPE = {"lo": -1.0, "hi": 1.0}  # anisotropies a in (1 +- a cos psi): |a| <= 1 keeps the sign


def _real(group: str, name: str, symbol: str, default: float, unit: str, description: str,
          **limits: Any) -> Param:
    return Param(name=name, group=group, type=float, default=float(default), unit=unit,
                 description=description, symbol=symbol,
                 schedulable=name in _SCHEDULABLE, **limits)


_TABLE: Final[tuple[Param, ...]] = (
    # alignment (paper eq. 15)
    _real("alignment", "g_ali", "gamma_Ali", 0.2, "rad/s",
          "alignment gain: tendency of a drone to align its heading with that of its neighbours "
          "(swept 0-0.4)", **_GAIN),
    _real("alignment", "a_ali", "alpha_Ali", 0.6, "",
          "alignment anisotropy in (1 + a_ali cos psi): neighbours ahead are followed more",
          **_SHAPE),
    _real("alignment", "d0_ali", "d0_Ali", 2.0, "m",
          "alignment distance from equilibrium: scale of the growth (d / d0_ali + 1)", **_LENGTH),
    _real("alignment", "l_ali", "l_Ali", 3.0, "m",
          "range of action of alignment, exp(-(d / l_ali)^2)", **_LENGTH),
    # attraction (paper eq. 16)
    _real("attraction", "g_att", "gamma_Att", 0.5, "rad/s",
          "attraction gain: regulates inter-individual spacing and promotes group cohesion "
          "(swept 0.2-0.8)", **_GAIN),
    _real("attraction", "a_att", "alpha_Att", -0.33, "",
          "attraction anisotropy in (1 - a_att cos psi): -0.33 makes neighbours ahead attract "
          "more", **_SHAPE),
    _real("attraction", "d0_att", "d0_Att", 3.0, "m",
          "attraction distance from equilibrium: repulsive closer than this, the only collision "
          "avoidance", **_LENGTH),
    _real("attraction", "l_att", "l_Att", 5.0, "m",
          "range of action of attraction, 1 / (1 + (d / l_att)^2)", **_LENGTH),
    # speed (paper eq. 13)
    _real("speed", "g_acc", "gamma_Acc", 0.3, "m/s",
          "speed gain: speed up towards neighbours ahead farther than d0_v, slow down when closer",
          **_GAIN),
    _real("speed", "d0_v", "d0_v", 3.5, "m", "speed distance from equilibrium", **_LENGTH),
    _real("speed", "l_acc", "l_Acc", 2.5, "m",
          "range of action of the speed interaction, 1 / (1 + d / l_acc)", **_LENGTH),
    _real("speed", "v0", "V0", 1.0, "m/s",
          "nominal longitudinal speed, commanded when there is no social input", **_SPEED),
    _real("speed", "v_min", "V_min", 0.2, "m/s", "lowest commanded longitudinal speed", **_SPEED),
    _real("speed", "v_max", "V_max", 2.0, "m/s", "highest commanded longitudinal speed",
          lo=0.0, hi=100.0, lo_open=True),
    # vertical (paper eqs. 14 and 17)
    _real("vertical", "g_z", "gamma_z", 0.2, "m/s",
          "vertical gain: keeps about d0_z of vertical separation from close neighbours", **_GAIN),
    _real("vertical", "d0_z", "d0_z", 2.0, "m",
          "vertical separation kept from close neighbours (0: fly level with them)",
          lo=0.0, hi=1000.0),
    _real("vertical", "a_z", "a_z", 1.0, "m",
          "vertical attraction distance: scale of the tanh of every vertical term", **_LENGTH),
    _real("vertical", "l_z", "l_z", 5.0, "m",
          "range of action of the vertical interaction and of vertical intruder avoidance",
          **_LENGTH),
    _real("vertical", "sigma_z", "sigma_z", 2.0, "",
          "vertical weighting of the coupled distance, which uses dz / sigma_z, so that vertically "
          "aligned agents do not meet in each other's air columns", lo=0.0, hi=100.0, lo_open=True),
    _real("vertical", "vz_max", "vz_max", 1.0, "m/s", "highest commanded climb or descent rate",
          **_SPEED),
    # wall: arena, floor and ceiling (docs/model.md section 4)
    Param(name="arena", group="wall", type=bool, default=True, unit="",
          description="fly inside the virtual circular arena with floor and ceiling; false = "
          "unbounded space (the authors' phase-diagram runs)", symbol="arena"),
    _real("wall", "r_a", "R_a", 25.0, "m",
          "radius of the circular arena (the paper's: 50 m diameter)", **_FAR),
    _real("wall", "g_w", "gamma_w", 1.5, "rad/s",
          "wall gain: repulsion from the border of the flying space", **_GAIN),
    _real("wall", "l_w", "l_w", 2.5, "m",
          "range of action of the wall; it also attenuates the social course terms near the wall",
          **_LENGTH),
    _real("wall", "e_w1", "epsilon_w1", 1.0, "",
          "first-harmonic anisotropy of the wall term, cos(theta_w)", lo=-10.0, hi=10.0),
    _real("wall", "e_w2", "epsilon_w2", 0.25, "",
          "second-harmonic anisotropy of the wall term, cos(2 theta_w)", lo=-10.0, hi=10.0),
    _real("wall", "z_min", "z_min", 5.0, "m",
          "floor of the flying space (the paper: flights between 5 and 15 m)", **_ALTITUDE),
    _real("wall", "z_max", "z_max", 15.0, "m", "ceiling of the flying space", **_ALTITUDE),
    _real("wall", "g_zw", "gamma_zw", 0.5, "m/s", "floor and ceiling repulsion gain", **_GAIN),
    _real("wall", "dz_w", "dz_w", 1.0, "m", "thickness of the floor and ceiling repulsion layers",
          **_LENGTH),
    # navigation (paper eqs. 19-20)
    _real("navigation", "z_alt", "z_alt", 10.0, "m",
          "target altitude (10 m during experiments and simulations)", **_ALTITUDE),
    _real("navigation", "g_perp", "gamma_perp", 0.5, "m/s",
          "intensity of the attraction to the target altitude", **_GAIN),
    _real("navigation", "g_par", "gamma_par", 0.1, "m/s",
          "vertical smoothing gain: smooths abrupt changes in vertical position", **_GAIN),
    _real("navigation", "g_nav", "gamma_nav", 0.0, "rad/s",
          "intensity of the attraction to a desired direction (not used in the paper)", **_GAIN),
    _real("navigation", "phi_target", "phi_nav", 0.0, "rad",
          "desired direction of the navigation term", lo=-math.pi, hi=math.pi,
          range_label="[-pi, pi]"),
    # intruder (docs/model.md section 5)
    _real("intruder", "g_rep", "gamma_Rep", 1.2, "rad/s",
          "horizontal repulsive intensity of the intruder", **_GAIN),
    _real("intruder", "l_rep", "l_Rep", 4.0, "m",
          "horizontal interaction distance with the intruder", **_LENGTH),
    _real("intruder", "g_zi", "gamma_zi", 1.0, "m/s",
          "vertical avoidance gain: a drone above the intruder climbs", **_GAIN),
    _real("intruder", "v_i", "V_I", 2.0, "m/s", "intruder speed",
          lo=0.0, hi=100.0, lo_open=True),
    _real("intruder", "z_i", "z_I", 10.0, "m", "intruder altitude, held constant", **_ALTITUDE),
    _real("intruder", "r_i", "R_I", 30.0, "m",
          "distance from the swarm barycentre at which each approach starts and ends", **_FAR),
    _real("intruder", "d_lock", "d_lock", 10.0, "m",
          "distance from the barycentre below which the intruder holds its heading", **_FAR),
    _real("intruder", "t_pause", "T_pause", 30.0, "s",
          "pause between approaches, letting the swarm relax", lo=0.0, hi=1e5),
    # neighbours (paper eq. 18; docs/model.md section 6)
    Param(name="k", group="neighbours", type=int, default=2, unit="",
          description="number of influential neighbours a drone interacts with (two in this "
          "study)", symbol="k", lo=1, hi=100_000),
    _real("neighbours", "t_share", "T_share", 0.5, "s",
          "period at which each drone broadcasts its state (dt_c in simulation, 1 s telemetry "
          "in the field); a whole number of control periods", lo=0.0, hi=3600.0, lo_open=True),
    _real("neighbours", "t_forget", "T_forget", 5.0, "s",
          "a peer unheard for longer than this is forgotten", **_FAR),
    Param(name="dead_reckoning", group="neighbours", type=bool, default=False, unit="",
          description="extrapolate each known peer state to the tick, u_j + v_j * age",
          symbol="dead_reckoning"),
    # rates (docs/model.md section 6)
    _real("rates", "dt_c", "dt_c", 0.5, "s",
          "control period: the command is updated at this fixed period (2 Hz)",
          lo=1e-4, hi=60.0),
    _real("rates", "h", "h", 0.05, "s",
          "physics step of the exact integration of the vehicle dynamics; divides dt_c",
          lo=1e-5, hi=1.0),
    _real("rates", "tau", "tau", 1.119, "s",
          "time constant of the calibrated first-order flight dynamics tau x' + x = x_d",
          lo=0.0, hi=100.0, lo_open=True),
    _real("rates", "omega_max", "omega_max", 2.0, "rad/s", "highest commanded turning rate",
          lo=0.0, hi=100.0, lo_open=True),
    # noise (docs/model.md section 6)
    _real("noise", "n_phi", "n_phi", 0.0035, "rad/s",
          "standard deviation of the Gaussian noise on the course command", **_STD),
    _real("noise", "n_v", "n_v", 0.01, "m/s",
          "standard deviation of the Gaussian noise on the speed command", **_STD),
    _real("noise", "n_z", "n_z", 0.05, "m/s",
          "standard deviation of the Gaussian noise on the climb command", **_STD),
    _real("noise", "sigma_gps", "sigma_gps", 0.0, "m",
          "standard deviation of the GPS noise on the positions agents observe",
          lo=0.0, hi=1000.0),
    _real("noise", "sigma_wind", "sigma_wind", 0.0, "m/s",
          "standard deviation of the wind gust, an Ornstein-Uhlenbeck process per axis", **_STD),
    _real("noise", "tau_wind", "tau_wind", 2.0, "s", "correlation time of the wind gust", **_FAR),
    # comms (docs/model.md section 6)
    _real("comms", "l0", "L0", 0.0, "s", "fixed latency of every message", lo=0.0, hi=3600.0),
    _real("comms", "jitter", "J", 0.0, "s",
          "latency jitter: a uniform extra delay in [0, J]", lo=0.0, hi=3600.0),
    Param(name="loss_model", group="comms", type=str, default="none", unit="",
          description="message loss on each directed link: none, Bernoulli(p_loss) or a "
          "Gilbert-Elliott chain", symbol="loss_model",
          choices=("none", "bernoulli", "gilbert_elliott")),
    _real("comms", "p_loss", "p_loss", 0.0, "",
          "Bernoulli loss probability of each message", **_PROB),
    _real("comms", "p_gb", "p_gb", 0.05, "",
          "Gilbert-Elliott probability of going from the good to the bad state, per message",
          **_PROB),
    _real("comms", "p_bg", "p_bg", 0.5, "",
          "Gilbert-Elliott probability of going from the bad to the good state, per message",
          **_PROB),
    _real("comms", "p_bad", "p_bad", 0.5, "",
          "Gilbert-Elliott loss probability in the bad state", **_PROB),
    _real("comms", "r_comm", "R_comm", math.inf, "m",
          "communication range: a message is dropped when the horizontal distance at send time "
          "exceeds it; inf = unlimited", lo=0.0, hi=math.inf, lo_open=True, allow_inf=True),
    # metrics (paper eqs. 21-23; docs/model.md sections 6-7)
    _real("metrics", "t_skip", "T_skip", 60.0, "s",
          "transient excluded from the per-run means", lo=0.0, hi=1e7),
    _real("metrics", "d_col", "d_col", 0.5, "m",
          "a tick whose minimal distance is below this counts as a collision",
          lo=0.0, hi=100.0, lo_open=True),
    _real("metrics", "r_init", "r_init", 5.0, "m",
          "radius of the disc in which the initial positions are drawn", **_FAR),
)

#: Every docs/model.md parameter by name, in docs/model.md's order (section 8 groups).
PARAMETERS: Final[Mapping[str, Param]] = MappingProxyType({p.name: p for p in _TABLE})
#: The groups of docs/model.md section 8, in order, with the names of their parameters.
GROUPS: Final[Mapping[str, tuple[str, ...]]] = MappingProxyType({
    g: tuple(p.name for p in _TABLE if p.group == g) for g in dict.fromkeys(p.group for p in _TABLE)
})
#: Preset paper-sim: docs/model.md section 8.
DEFAULTS: Final[Mapping[str, ParamValue]] = MappingProxyType({p.name: p.default for p in _TABLE})
#: The presets: paper-sim is DEFAULTS; field adds the paper's sim-to-real gap (1 Hz telemetry,
#: GPS noise, wind, radio latency and loss; docs/model.md section 8).
PRESETS: Final[Mapping[str, Mapping[str, ParamValue]]] = MappingProxyType({
    "paper-sim": DEFAULTS,
    "field": MappingProxyType({
        **DEFAULTS,
        "t_share": 1.0,
        "sigma_gps": 0.1,
        "sigma_wind": 0.3,
        "tau_wind": 2.0,
        "l0": 0.1,
        "jitter": 0.2,
        "loss_model": "bernoulli",
        "p_loss": 0.05,
    }),
})


def preset_params(name: str) -> dict[str, ParamValue]:
    """A copy of the complete parameter set of a preset."""
    if not isinstance(name, str) or name not in PRESETS:
        raise ScenarioError([Issue("preset", f"unknown preset {_show(name)}: allowed one of "
                                   + ", ".join(map(repr, PRESETS)) + _suggest(name, PRESETS))])
    return dict(PRESETS[name])


def format_parameter_table() -> str:
    """The parameter table as Markdown, for documentation and `flockz` help output."""
    rows = ["| group | name | type | default | allowed | unit | meaning |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for p in _TABLE:
        default = _toml_value(p.default)
        allowed = p.range_text().removesuffix(f" {p.unit}") if p.unit else p.range_text()
        rows.append(f"| {p.group} | `{p.name}` | {p.type.__name__} | {default} | {allowed} "
                    f"| {p.unit} | {p.description} |")
    return "\n".join(rows) + "\n"


# --------------------------------------------------------------------------------------------------
# Cross-field rules


def _is_multiple(value: float, period: float) -> bool:
    """Whether value is a whole number (>= 1) of periods, to MULTIPLE_RTOL relative."""
    n = round(value / period)
    return n >= 1 and abs(n * period - value) <= MULTIPLE_RTOL * value


@dataclass(frozen=True)
class CrossRule:
    """A rule tying several fields; `check` returns what is wrong, or None.

    `initial_only` rules concern the initial state (the disc of initial positions) and are not
    re-checked after schedule events.
    """

    fields: tuple[str, ...]
    check: Callable[[Mapping[str, ParamValue], int], str | None]
    initial_only: bool = False

    @property
    def path(self) -> str:
        return ", ".join(f if f == "agents" else f"params.{f}" for f in self.fields)


def _speeds(p: Mapping[str, Any], _n: int) -> str | None:
    if p["v_min"] <= p["v0"] <= p["v_max"]:
        return None
    return (f"need v_min <= v0 <= v_max, got v_min = {_show(p['v_min'])}, v0 = {_show(p['v0'])}, "
            f"v_max = {_show(p['v_max'])}")


def _altitudes(p: Mapping[str, Any], _n: int) -> str | None:
    if p["z_min"] < p["z_alt"] < p["z_max"]:
        return None
    return (f"need z_min < z_alt < z_max, got z_min = {_show(p['z_min'])}, "
            f"z_alt = {_show(p['z_alt'])}, z_max = {_show(p['z_max'])}")


def _steps(p: Mapping[str, Any], _n: int) -> str | None:
    if _is_multiple(p["dt_c"], p["h"]):
        return None
    return (f"dt_c = {_show(p['dt_c'])} s must be a whole number (>= 1) of physics steps "
            f"h = {_show(p['h'])} s, to {MULTIPLE_RTOL:g} relative (dt_c / h = "
            f"{p['dt_c'] / p['h']:.6g})")


def _share(p: Mapping[str, Any], _n: int) -> str | None:
    if _is_multiple(p["t_share"], p["dt_c"]):
        return None
    return (f"t_share = {_show(p['t_share'])} s must be a whole number (>= 1) of control periods "
            f"dt_c = {_show(p['dt_c'])} s, to {MULTIPLE_RTOL:g} relative (t_share / dt_c = "
            f"{p['t_share'] / p['dt_c']:.6g})")


def _forget(p: Mapping[str, Any], _n: int) -> str | None:
    # Forgetting peers faster than they broadcast would leave every drone without neighbours.
    if p["t_forget"] >= p["t_share"]:
        return None
    return (f"t_forget = {_show(p['t_forget'])} s is shorter than the broadcast period "
            f"t_share = {_show(p['t_share'])} s: need t_forget >= t_share")


def _lock(p: Mapping[str, Any], _n: int) -> str | None:
    if p["d_lock"] < p["r_i"]:
        return None
    return (f"the intruder must start outside its lock distance: need d_lock < r_i, got "
            f"d_lock = {_show(p['d_lock'])} m, r_i = {_show(p['r_i'])} m")


def _init_in_arena(p: Mapping[str, Any], _n: int) -> str | None:
    if not p["arena"] or p["r_init"] < p["r_a"]:
        return None
    return (f"the initial disc must lie inside the arena: need r_init < r_a when arena = true, "
            f"got r_init = {_show(p['r_init'])} m, r_a = {_show(p['r_a'])} m")


def _init_room(p: Mapping[str, Any], n: int) -> str | None:
    half = INIT_SPACING / 2
    room = INIT_PACKING * ((p["r_init"] + half) / half) ** 2
    if n <= room:
        return None
    need = half * math.sqrt(n / INIT_PACKING) - half
    return (f"agents = {n} cannot be placed {INIT_SPACING:g} m apart in a disc of r_init = "
            f"{_show(p['r_init'])} m (room for at most {int(room)}): need r_init >= "
            f"{math.ceil(need * 10) / 10:g} m")


#: The cross-field rules, each naming every field it involves.
CROSS_RULES: Final[tuple[CrossRule, ...]] = (
    CrossRule(("v_min", "v0", "v_max"), _speeds),
    CrossRule(("z_min", "z_alt", "z_max"), _altitudes),
    CrossRule(("dt_c", "h"), _steps),
    CrossRule(("t_share", "dt_c"), _share),
    CrossRule(("t_forget", "t_share"), _forget),
    CrossRule(("d_lock", "r_i"), _lock),
    CrossRule(("arena", "r_init", "r_a"), _init_in_arena, initial_only=True),
    CrossRule(("agents", "r_init"), _init_room, initial_only=True),
)


# --------------------------------------------------------------------------------------------------
# Schedule and intruder


class ScheduleEvent(NamedTuple):
    """At time t (s), set parameter `param` to `value`."""

    t: float
    param: str
    value: float


@dataclass(frozen=True)
class IntruderPlan:
    """An intruder (docs/model.md section 5): first approach at `start` s, attack angles in degrees
    (0 = frontal; cycled, one per approach), `approaches` approaches in all (0 = unlimited)."""

    start: float = 0.0
    attack_angles: tuple[float, ...] = (0.0,)
    approaches: int = 0


# Scenario-level fields, checked like parameters (their ranges are part of the format).
_AGENTS = Param(name="agents", group="scenario", type=int, default=10, unit="",
                description="number of drones N", lo=2, hi=100_000)
_DURATION = Param(name="duration", group="scenario", type=float, default=300.0, unit="s",
                  description="length of the run", lo=0.0, hi=1e7, lo_open=True)
_RECORD_EVERY = Param(name="record_every", group="scenario", type=int, default=1, unit="",
                      description="control ticks between recorded rows", lo=1, hi=10**9)
_APPROACHES = Param(name="approaches", group="intruder", type=int, default=0, unit="",
                    description="number of approaches, 0 = unlimited", lo=0, hi=10**6)
_ANGLE = Param(name="attack_angle", group="intruder", type=float, default=0.0, unit="degrees",
               description="bearing of an approach relative to the swarm's mean course",
               lo=-360.0, hi=360.0)
_ENABLED = Param(name="enabled", group="intruder", type=bool, default=True, unit="",
                 description="whether the intruder flies")
_STEP = Param(name="step", group="ramp", type=float, default=0.0, unit="",
              description="ramp increment", range_label="a finite number other than 0")
_EVERY = Param(name="every", group="ramp", type=float, default=60.0, unit="s",
               description="period", lo=0.0, hi=1e7, lo_open=True)
_BOUND = Param(name="stop", group="ramp", type=float, default=0.0, unit="",
               description="ramp bound", range_label="a finite number")

_TOP_KEYS: Final = ("name", "description", "preset", "agents", "duration", "record_every",
                    "params", "schedule", "ramp", "switching", "intruder")
_FIELDS: Final = ("name", "preset", "agents", "duration", "record_every", "params", "schedule",
                  "intruder", "description")
_MAX_ANGLES: Final = 1000
_MAX_SWITCH_VALUES: Final = 1000


def _dec(x: float) -> Decimal:
    """The decimal a user wrote: repr is the shortest string that reads back as this float."""
    return Decimal(repr(float(x)))


def _count_below(duration: float, every: float) -> int:
    """How many n >= 0 have n * every < duration (exactly, in decimal)."""
    with localcontext() as ctx:
        ctx.prec = 60
        return int((_dec(duration) / _dec(every)).to_integral_value(rounding=ROUND_CEILING))


class _Checker:
    """Collects the problems of one document; raises them together at the end of each phase.

    Phases exist because later checks need earlier results: the duration needs a valid dt_c, the
    schedule needs the duration, and cross-field rules need every field they read.
    """

    def __init__(self, source: str | None) -> None:
        self.source = source
        self.issues: list[Issue] = []

    def bad(self, path: str, message: str) -> None:
        self.issues.append(Issue(path, message))

    def end_phase(self) -> None:
        if self.issues:
            raise ScenarioError(self.issues, self.source)

    def value(self, spec: Param, value: object, path: str) -> Any:
        """spec.check(value), recording a failure at path (and returning None)."""
        try:
            return spec.check(value)
        except _Bad as exc:
            self.bad(path, str(exc))
            return None

    def table(self, value: object, path: str, keys: Sequence[str],
              required: Sequence[str] = ()) -> dict[str, Any] | None:
        """The table at path as a dict, with unknown and missing keys recorded."""
        where = path or "the document"
        if not isinstance(value, Mapping):
            self.bad(path, f"expected a table, got {_show(value)}")
            return None
        out: dict[str, Any] = {}
        for key, item in value.items():
            if not isinstance(key, str):
                self.bad(path, f"keys must be strings, got {_show(key)}")
            elif key not in keys:
                sub = f"{path}.{key}" if path else key
                known = f" (known: {', '.join(keys)})" if len(keys) <= 12 else ""
                self.bad(sub, f"unknown field {key!r} in {where}{_suggest(key, keys)}{known}")
            else:
                out[key] = item
        for key in required:
            if key not in out:
                self.bad(f"{path}.{key}" if path else key, f"missing required field {key!r}")
        return out

    def text(self, value: object, path: str) -> str | None:
        if not isinstance(value, str):
            self.bad(path, f"expected a string, got {_show(value)}")
            return None
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            self.bad(path, f"{_show(value)} is not valid Unicode (lone surrogate)")
            return None
        return value

    def schedulable(self, value: object, path: str) -> Param | None:
        """The parameter a schedule entry names, if a schedule may change it."""
        if not isinstance(value, str):
            self.bad(path, f"expected a parameter name, got {_show(value)}")
            return None
        allowed = "schedulable: " + ", ".join(p.name for p in _TABLE if p.schedulable)
        spec = PARAMETERS.get(value)
        if spec is None:
            self.bad(path, f"unknown parameter {value!r}{_suggest(value, PARAMETERS)}; {allowed}")
            return None
        if not spec.schedulable:
            why = (f"is a {spec.type.__name__} parameter" if spec.type is not float else
                   "is fixed for the whole run")
            self.bad(path, f"{value!r} cannot be scheduled: it {why}; {allowed}")
            return None
        return spec


def _event_entry(item: object) -> object:
    """A schedule entry as a table: (t, param, value) sequences are accepted from Python."""
    if isinstance(item, Sequence) and not isinstance(item, (str, bytes)) and len(item) == 3:
        return {"t": item[0], "param": item[1], "value": item[2]}
    return item


def _plain_intruder(value: object) -> object:
    if isinstance(value, IntruderPlan):
        return {"enabled": True, "start": value.start, "attack_angles": value.attack_angles,
                "approaches": value.approaches}
    return value


def _build(doc: object, source: str | None, default_name: str) -> dict[str, Any]:
    """Validate a TOML-shaped document; the normalised Scenario fields, or ScenarioError."""
    ck = _Checker(source)
    top = ck.table(doc, "", _TOP_KEYS)
    ck.end_phase()
    assert top is not None

    name = ck.text(top.get("name", default_name), "name")
    if name is not None and not _NAME_RE.fullmatch(name):
        ck.bad("name", f"{_show(name)} is not a valid name: allowed 1-100 characters from "
                       "A-Z a-z 0-9 _ . -, starting with a letter or digit")
    description = ck.text(top.get("description", ""), "description")
    preset = top.get("preset", "paper-sim")
    if not isinstance(preset, str) or preset not in PRESETS:
        ck.bad("preset", f"unknown preset {_show(preset)}: allowed one of "
                         + ", ".join(map(repr, PRESETS)) + _suggest(preset, PRESETS))
        preset = "paper-sim"
    agents = ck.value(_AGENTS, top.get("agents", _AGENTS.default), "agents")
    duration = ck.value(_DURATION, top.get("duration", _DURATION.default), "duration")
    record_every = ck.value(_RECORD_EVERY, top.get("record_every", _RECORD_EVERY.default),
                            "record_every")
    params = dict(PRESETS[preset])
    overrides = ck.table(top.get("params", {}), "params", list(PARAMETERS))
    for key, value in (overrides or {}).items():
        checked = ck.value(PARAMETERS[key], value, f"params.{key}")
        if checked is not None:
            params[key] = checked
    ck.end_phase()

    for rule in CROSS_RULES:
        problem = rule.check(params, agents)
        if problem:
            ck.bad(rule.path, problem)
    ck.end_phase()

    duration = _round_duration(duration, float(params["dt_c"]))
    intruder = _build_intruder(ck, top.get("intruder"), duration)
    events = _build_schedule(ck, top, duration)
    ck.end_phase()

    _check_along_schedule(ck, params, agents, events)
    ck.end_phase()
    events.sort(key=lambda e: e[0].t)  # stable: equal times keep the order they were written in
    return {"name": name, "preset": preset, "agents": agents, "duration": duration,
            "record_every": record_every, "params": params,
            "schedule": tuple(event for event, _ in events), "intruder": intruder,
            "description": description}


def _round_duration(duration: float, dt_c: float) -> float:
    """The duration as a whole number of ticks: kept if within tolerance, else the next tick."""
    ticks = duration / dt_c
    nearest = round(ticks)
    if nearest >= 1 and abs(nearest - ticks) <= MULTIPLE_RTOL * ticks:
        return duration
    return math.ceil(ticks) * dt_c


def _build_intruder(ck: _Checker, spec: object, duration: float) -> IntruderPlan | None:
    if spec is None:
        return None
    d = ck.table(_plain_intruder(spec), "intruder",
                 ("enabled", "start", "attack_angles", "approaches"))
    if d is None:
        return None
    enabled = ck.value(_ENABLED, d.get("enabled", True), "intruder.enabled")
    start_spec = dataclasses.replace(_DURATION, name="start", lo=0.0, lo_open=False,
                                     hi=duration, hi_open=True)
    start = ck.value(start_spec, d.get("start", 0.0), "intruder.start")
    approaches = ck.value(_APPROACHES, d.get("approaches", 0), "intruder.approaches")
    raw = d.get("attack_angles", [0.0])
    angles: list[float] = []
    if isinstance(raw, (str, bytes)) or not isinstance(raw, Sequence):
        ck.bad("intruder.attack_angles", f"expected a list of angles in degrees, got "
                                         f"{_show(raw)}; allowed 1-{_MAX_ANGLES} angles in "
                                         f"{_ANGLE.range_text()}")
    elif not 1 <= len(raw) <= _MAX_ANGLES:
        ck.bad("intruder.attack_angles", f"got {len(raw)} angles: allowed 1-{_MAX_ANGLES} "
                                         f"angles in {_ANGLE.range_text()}")
    else:
        for i, angle in enumerate(raw):
            checked = ck.value(_ANGLE, angle, f"intruder.attack_angles[{i}]")
            if checked is not None:
                angles.append(checked)
    if not enabled or ck.issues:
        return None
    return IntruderPlan(start=start, attack_angles=tuple(angles), approaches=approaches)


def _build_schedule(ck: _Checker, top: Mapping[str, Any],
                    duration: float) -> list[tuple[ScheduleEvent, str]]:
    """Explicit, ramp and switching events, each with the path it came from."""
    events: list[tuple[ScheduleEvent, str]] = []
    raw = top.get("schedule", [])
    if isinstance(raw, (str, bytes, Mapping)) or not isinstance(raw, Sequence):
        ck.bad("schedule", f"expected a list of events (TOML [[schedule]] tables), got "
                           f"{_show(raw)}")
        raw = []
    elif len(raw) > MAX_EVENTS:
        ck.bad("schedule", f"{len(raw)} events: allowed at most {MAX_EVENTS}")
        raw = []
    t_spec = dataclasses.replace(_DURATION, name="t", lo=0.0, lo_open=False, hi=duration)
    for i, item in enumerate(raw):
        path = f"schedule[{i}]"
        d = ck.table(_event_entry(item), path, ("t", "param", "value"), ("t", "param", "value"))
        if d is None or len(d) < 3:
            continue
        t = ck.value(t_spec, d["t"], f"{path}.t")
        spec = ck.schedulable(d["param"], f"{path}.param")
        value = ck.value(spec, d["value"], f"{path}.value") if spec else None
        if t is not None and spec is not None and value is not None:
            events.append((ScheduleEvent(t, spec.name, value), path))
    if "ramp" in top:
        events += _expand_ramp(ck, top["ramp"], duration, MAX_EVENTS - len(events))
    if "switching" in top:
        events += _expand_switching(ck, top["switching"], duration, MAX_EVENTS - len(events))
    seen: dict[tuple[float, str], str] = {}
    for event, path in events:
        first = seen.setdefault((event.t, event.param), path)
        if first != path:
            ck.bad(path, f"sets {event.param} at t = {_show(event.t)} s, which {first} already "
                         "sets: one event per parameter and time")
    return events


def _expand_ramp(ck: _Checker, spec: object, duration: float,
                 room: int) -> list[tuple[ScheduleEvent, str]]:
    keys = ("param", "start", "step", "every", "stop")
    d = ck.table(spec, "ramp", keys, keys)
    if d is None or len(d) < len(keys):
        return []
    param = ck.schedulable(d["param"], "ramp.param")
    start = ck.value(param, d["start"], "ramp.start") if param else None
    if start is not None and math.isinf(start):
        ck.bad("ramp.start", f"{_show(start)} is not allowed: a ramp starts from a finite value "
                             f"in {param.range_text() if param else ''}")
        start = None
    step = ck.value(_STEP, d["step"], "ramp.step")
    if step == 0.0:
        ck.bad("ramp.step", f"{_show(step)} is not allowed: {_STEP.range_text()}")
        step = None
    every = ck.value(_EVERY, d["every"], "ramp.every")
    stop = ck.value(_BOUND, d["stop"], "ramp.stop")
    if param is None or start is None or step is None or every is None or stop is None:
        return []
    if (stop - start) * step < 0:
        ck.bad("ramp.stop", f"stop = {_show(stop)} is on the wrong side of start = "
                            f"{_show(start)} for step = {_show(step)}: allowed stop "
                            f"{'>=' if step > 0 else '<='} start")
        return []
    with localcontext() as ctx:
        ctx.prec = 60
        levels = int(((_dec(stop) - _dec(start)) / _dec(step))
                     .to_integral_value(rounding=ROUND_FLOOR)) + 1
    count = min(levels, _count_below(duration, every))
    if count > room:
        ck.bad("ramp", f"expands to {count} events: allowed at most {MAX_EVENTS} in a schedule")
        return []
    out = []
    for n in range(count):
        with localcontext() as ctx:
            ctx.prec = 60
            t = float(n * _dec(every))
            raw_value = float(_dec(start) + n * _dec(step))
        value = ck.value(param, raw_value, f"ramp (value at t = {_show(t)} s)")
        if value is None:
            break  # the ramp is monotone: every later value is out of range too
        out.append((ScheduleEvent(t, param.name, value), "ramp"))
    return out


def _expand_switching(ck: _Checker, spec: object, duration: float,
                      room: int) -> list[tuple[ScheduleEvent, str]]:
    keys = ("param", "values", "every")
    d = ck.table(spec, "switching", keys, keys)
    if d is None or len(d) < len(keys):
        return []
    param = ck.schedulable(d["param"], "switching.param")
    every = ck.value(_EVERY, d["every"], "switching.every")
    raw = d["values"]
    values: list[float] = []
    if isinstance(raw, (str, bytes)) or not isinstance(raw, Sequence):
        ck.bad("switching.values", f"expected a list of 2 or more values, got {_show(raw)}")
    elif not 2 <= len(raw) <= _MAX_SWITCH_VALUES:
        ck.bad("switching.values", f"got {len(raw)} value(s): allowed 2-{_MAX_SWITCH_VALUES} "
                                   f"values in {param.range_text() if param else 'range'}")
    elif param is not None:
        for i, value in enumerate(raw):
            checked = ck.value(param, value, f"switching.values[{i}]")
            if checked is not None:
                values.append(checked)
        if len(values) == len(raw):
            for i, value in enumerate(values):
                after = (i + 1) % len(values)
                if value == values[after]:
                    ck.bad(f"switching.values[{after}]",
                           f"{_show(value)} equals the value before it (values cycle): each "
                           "switch must change the value")
                    break
    if param is None or every is None or len(values) < 2 or ck.issues:
        return []
    count = _count_below(duration, every)
    if count > room:
        ck.bad("switching", f"expands to {count} events: allowed at most {MAX_EVENTS} in a "
                            "schedule")
        return []
    out = []
    for n in range(count):
        with localcontext() as ctx:
            ctx.prec = 60
            t = float(n * _dec(every))
        out.append((ScheduleEvent(t, param.name, values[n % len(values)]), "switching"))
    return out


def _check_along_schedule(ck: _Checker, params: Mapping[str, ParamValue], agents: int,
                          events: Sequence[tuple[ScheduleEvent, str]]) -> None:
    """Apply the events time by time and re-check the cross-field rules after each time."""
    state = dict(params)
    rules = [r for r in CROSS_RULES if not r.initial_only]
    by_time: dict[float, list[tuple[ScheduleEvent, str]]] = {}
    for event, path in events:
        by_time.setdefault(event.t, []).append((event, path))
    for t in sorted(by_time):
        group = by_time[t]
        changed = {event.param for event, _ in group}
        for event, _ in group:
            state[event.param] = event.value
        for rule in rules:
            if changed.isdisjoint(rule.fields):
                continue
            problem = rule.check(state, agents)
            if problem:
                sources = ", ".join(dict.fromkeys(path for _, path in group))
                ck.bad(group[0][1], f"after the events at t = {_show(t)} s ({sources}), "
                                    f"{rule.path}: {problem}")


# --------------------------------------------------------------------------------------------------
# Scenario


@dataclass(frozen=True, repr=False)
class Scenario:
    """One validated run: swarm size, duration, complete parameters, schedule and intruder.

    Build it with `load`, `from_toml`, `from_dict`, `from_preset` or `builtin`; direct construction
    validates too. `params` is read-only (a mapping proxy) because it was validated as a whole:
    change it with `with_params`, which validates again.
    """

    name: str
    preset: str = "paper-sim"
    agents: int = 10
    duration: float = 300.0
    record_every: int = 1
    params: Mapping[str, ParamValue] = field(default_factory=dict)
    schedule: tuple[ScheduleEvent, ...] = ()
    intruder: IntruderPlan | None = None
    description: str = ""

    def __post_init__(self) -> None:
        raw = {f: getattr(self, f) for f in _FIELDS}
        if raw["intruder"] is None:
            del raw["intruder"]
        for key, value in _build(raw, None, "scenario").items():
            object.__setattr__(self, key, value)
        object.__setattr__(self, "params", MappingProxyType(self.params))

    @classmethod
    def _make(cls, fields: Mapping[str, Any]) -> Scenario:
        """A Scenario from fields that _build has already validated (skips __post_init__)."""
        self = object.__new__(cls)
        for key, value in fields.items():
            object.__setattr__(self, key, value)
        object.__setattr__(self, "params", MappingProxyType(dict(fields["params"])))
        return self

    # ---- construction ----------------------------------------------------------------------

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, source: str | None = None,
                  default_name: str = "scenario") -> Scenario:
        """A Scenario from a TOML-shaped mapping (the format of the module docstring).

        From Python, `schedule` entries may also be (t, param, value) sequences and `intruder`
        an IntruderPlan.
        """
        return cls._make(_build(d, source, default_name))

    @classmethod
    def from_toml(cls, text: str | bytes, source: str = "<string>",
                  default_name: str = "scenario") -> Scenario:
        """A Scenario from TOML text; `source` names it in error messages."""
        if isinstance(text, bytes):
            try:
                text = text.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise ScenarioError(f"not valid UTF-8 at byte {exc.start}", source) from None
        if not isinstance(text, str):
            raise ScenarioError(f"expected TOML text, got {_show(text)}", source)
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"invalid TOML: {exc}", source) from None
        except RecursionError:
            raise ScenarioError("invalid TOML: nested too deeply", source) from None
        return cls.from_dict(doc, source=source, default_name=default_name)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Scenario:
        """A Scenario from a TOML file; its name defaults to the file's stem."""
        try:
            data = Path(path).read_bytes()
        except (OSError, TypeError, ValueError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise ScenarioError(f"cannot read the scenario file: {reason}", str(path)) from None
        stem = re.sub(r"[^A-Za-z0-9_.-]", "-", Path(path).stem).lstrip("_.-")[:100]
        return cls.from_toml(data, source=str(path), default_name=stem or "scenario")

    @staticmethod
    def builtin_names() -> list[str]:
        """The names of the scenarios bundled with flockz (python/flockz/scenarios/*.toml)."""
        return sorted(p.name.removesuffix(".toml") for p in _scenario_dir().iterdir()
                      if p.name.endswith(".toml"))

    @classmethod
    def builtin(cls, name: str) -> Scenario:
        """A bundled scenario by name (see builtin_names)."""
        names = cls.builtin_names()
        if name not in names:
            raise ScenarioError([Issue("builtin", f"no bundled scenario {_show(name)}: allowed "
                                       f"one of {', '.join(map(repr, names))}"
                                       f"{_suggest(name, names)}")])
        text = (_scenario_dir() / f"{name}.toml").read_text(encoding="utf-8")
        return cls.from_toml(text, source=f"scenarios/{name}.toml", default_name=name)

    @staticmethod
    def from_preset(preset: str = "paper-sim", /, **overrides: Any) -> Scenario:
        """A steady run of a preset, named after it; keyword arguments set scenario fields
        (name, agents, duration, ...) or parameters (g_ali=0.1, ...)."""
        named = isinstance(preset, str) and _NAME_RE.fullmatch(preset)
        doc: dict[str, Any] = {"name": preset if named else "scenario", "preset": preset}
        params: dict[str, Any] = {}
        problems = []
        for key, value in overrides.items():
            if key in PARAMETERS:
                params[key] = value
            elif key in _FIELDS and key != "preset":
                doc[key] = value
            else:
                problems.append(Issue(key, f"unknown field or parameter {key!r}"
                                      f"{_suggest(key, [*_FIELDS, *PARAMETERS])}"))
        if problems:
            raise ScenarioError(problems)
        if params:
            given = doc.get("params", {})
            # A non-table `params` is left in place so that its type error is reported.
            if isinstance(given, Mapping):
                doc["params"] = {**given, **params}
        if doc.get("intruder", "") is None:
            del doc["intruder"]
        return Scenario.from_dict(doc)

    # ---- derived scenarios -----------------------------------------------------------------

    def with_params(self, **changes: Any) -> Scenario:
        """The same scenario with some parameters changed, validated again."""
        unknown = [Issue(f"params.{k}", f"unknown parameter {k!r}{_suggest(k, PARAMETERS)}")
                   for k in changes if k not in PARAMETERS]
        if unknown:
            raise ScenarioError(unknown)
        doc = self.to_dict()
        doc["params"] = {**doc["params"], **changes}
        return Scenario.from_dict(doc)

    def replace(self, **changes: Any) -> Scenario:
        """The same scenario with some fields changed, validated again.

        `params` replaces the overrides (parameters not given come from the preset). Changing
        `preset` alone keeps the parameters that differ from the old preset and takes the others
        from the new one. Shortening `duration` alone drops the schedule events after the new
        end, as a ramp is cut at the end of the run (a quick test of the ramp scenario).
        """
        unknown = [Issue(k, f"unknown field {k!r}{_suggest(k, _FIELDS)}; known fields: "
                         f"{', '.join(_FIELDS)}") for k in changes if k not in _FIELDS]
        if unknown:
            raise ScenarioError(unknown)
        doc = self.to_dict()
        if "preset" in changes and "params" not in changes:
            doc["params"] = self.overrides()
        end = changes.get("duration")
        if "schedule" not in changes and isinstance(end, numbers.Real) \
                and not isinstance(end, bool):
            doc["schedule"] = [e for e in doc["schedule"] if e["t"] <= end]
        for key, value in changes.items():
            doc[key] = value
        if doc.get("intruder", "") is None:
            del doc["intruder"]
        return Scenario.from_dict(doc)

    def overrides(self) -> dict[str, ParamValue]:
        """The parameters whose value differs from the preset."""
        base = PRESETS[self.preset]
        return {k: v for k, v in self.params.items() if v != base[k]}

    # ---- output ----------------------------------------------------------------------------

    def tick_count(self) -> int:
        """The number of control ticks of the run, duration / dt_c."""
        return round(self.duration / float(self.params["dt_c"]))

    def to_dict(self) -> dict[str, Any]:
        """The TOML-shaped document of this scenario (complete; from_dict reads it back)."""
        doc: dict[str, Any] = {
            "name": self.name, "description": self.description, "preset": self.preset,
            "agents": self.agents, "duration": self.duration, "record_every": self.record_every,
            "params": dict(self.params),
            "schedule": [{"t": e.t, "param": e.param, "value": e.value} for e in self.schedule],
        }
        if self.intruder is not None:
            doc["intruder"] = {"enabled": True, "start": self.intruder.start,
                               "attack_angles": list(self.intruder.attack_angles),
                               "approaches": self.intruder.approaches}
        return doc

    def to_toml(self) -> str:
        """This scenario as TOML, with every parameter written out, so that the file means the
        same whatever the preset defaults become."""
        lines = ["# flockz scenario written by Scenario.to_toml(): every parameter is listed, so",
                 "# this file does not depend on the preset's defaults.", ""]
        for key in ("name", "description", "preset", "agents", "duration", "record_every"):
            lines.append(f"{key} = {_toml_value(getattr(self, key))}")
        lines += ["", "[params]"]
        for group, names in GROUPS.items():
            lines.append(f"# {group}")
            for pname in names:
                unit = PARAMETERS[pname].unit
                comment = f"  # {unit}" if unit else ""
                lines.append(f"{pname} = {_toml_value(self.params[pname])}{comment}")
        if self.intruder is not None:
            lines += ["", "[intruder]", "enabled = true",
                      f"start = {_toml_value(self.intruder.start)}",
                      f"attack_angles = {_toml_value(list(self.intruder.attack_angles))}",
                      f"approaches = {self.intruder.approaches}"]
        for event in self.schedule:
            lines += ["", "[[schedule]]", f"t = {_toml_value(event.t)}",
                      f"param = {_toml_value(event.param)}",
                      f"value = {_toml_value(event.value)}"]
        return "\n".join(lines) + "\n"

    def to_json(self) -> str:
        """The JSON the Rust engine reads.

        {"name", "agents", "duration", "record_every", "params": {every parameter},
        "schedule": [{"t", "param", "value"}, ...] sorted by t (stable), "intruder": null or
        {"start", "attack_angles" (radians, math.radians of the degrees), "approaches"}}.
        An infinite value (only r_comm may be one: unlimited) is written as null. Floats are
        written with repr, which reads back as the same double. The scenario is immutable, so the
        text is written once (a sweep's jobs share one scenario per grid point).
        """
        text: str | None = self.__dict__.get("_json")
        if text is not None:
            return text

        def finite_or_null(x: ParamValue) -> ParamValue | None:
            return None if isinstance(x, float) and math.isinf(x) else x

        payload = {
            "name": self.name,
            "agents": self.agents,
            "duration": self.duration,
            "record_every": self.record_every,
            "params": {k: finite_or_null(v) for k, v in self.params.items()},
            "schedule": [{"t": e.t, "param": e.param, "value": finite_or_null(e.value)}
                         for e in sorted(self.schedule, key=lambda e: e.t)],
            "intruder": None if self.intruder is None else {
                "start": self.intruder.start,
                "attack_angles": [math.radians(a) for a in self.intruder.attack_angles],
                "approaches": self.intruder.approaches,
            },
        }
        text = json.dumps(payload, allow_nan=False)
        object.__setattr__(self, "_json", text)
        return text

    # ---- dunder ----------------------------------------------------------------------------

    def __hash__(self) -> int:
        return hash((self.name, self.preset, self.agents, self.duration, self.record_every,
                     tuple(self.params.items()), self.schedule, self.intruder, self.description))

    def __reduce__(self) -> tuple[Any, ...]:
        # A mapping proxy cannot be pickled; rebuild from the plain document instead.
        return (_scenario_from_dict, (self.to_dict(),))

    def __repr__(self) -> str:
        intruder = "None" if self.intruder is None else repr(self.intruder)
        return (f"Scenario(name={self.name!r}, preset={self.preset!r}, agents={self.agents}, "
                f"duration={self.duration!r}, record_every={self.record_every}, "
                f"overrides={self.overrides()!r}, schedule=<{len(self.schedule)} events>, "
                f"intruder={intruder})")


def _scenario_from_dict(doc: Mapping[str, Any]) -> Scenario:
    return Scenario.from_dict(doc)


def _scenario_dir() -> Any:
    return resources.files("flockz") / "scenarios"


# --------------------------------------------------------------------------------------------------
# TOML writing (tomllib only reads)

_TOML_ESCAPES: Final = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n",
                        "\f": "\\f", "\r": "\\r"}


def _toml_str(s: str) -> str:
    out = []
    for ch in s:
        if ch in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def schedule_ticks(scenario: Scenario) -> dict[int, dict[str, float]]:
    """``{tick: {param: value}}``: when the engine applies each schedule event (the first tick at
    or after its time, as ``World::apply_schedule``), later events of a tick winning."""
    dt_c = float(scenario.params["dt_c"])
    out: dict[int, dict[str, float]] = {}
    ticks = scenario.tick_count()
    for event in sorted(scenario.schedule, key=lambda e: e.t):
        tick = next((k for k in range(ticks + 1) if event.t <= k * dt_c + 1e-9), None)
        if tick is not None:
            out.setdefault(tick, {})[event.param] = float(event.value)
    return out
