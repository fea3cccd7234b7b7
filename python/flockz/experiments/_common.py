"""What every experiment shares: its run context, CSV/JSON output, figure captions, grids.

Each experiment writes into ``<root>/<name>/`` (root default ``out/experiments``): CSV data, PNG
figures, and ``meta.json`` (seeds, runs, N, preset, arena, flockz version, wall time, command
line) that the report reads to state where every number came from.
"""

from __future__ import annotations

import functools
import json
import math
import platform
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.layout_engine import ConstrainedLayoutEngine  # noqa: E402

import flockz  # noqa: E402
from flockz.model.figures import caption  # noqa: E402
from flockz.model.scenario import Scenario  # noqa: E402
from flockz.model.table import write_csv  # noqa: E402

DEFAULT_ROOT = Path("out/experiments")



@dataclass
class Context:
    """One experiment's run: where it writes, how big it is, and its bookkeeping."""

    name: str
    out: Path
    quick: bool
    progress: bool = True
    #: The parameter preset the campaign runs (``--preset``; the paper's is paper-sim).
    preset: str = "paper-sim"
    #: Parameters changed from the preset for the whole campaign (``--set NAME=VALUE``), by
    #: :meth:`rebase`; the experiment's own choices (its axes, its scenario's settings) stay its own.
    changes: dict[str, Any] = field(default_factory=dict)
    argv: Sequence[str] = field(default_factory=lambda: list(sys.argv))
    #: Where the sweeps ran: "this process", or the cluster's description.
    where: str = "this process"
    started: float = field(default_factory=time.perf_counter)
    files: list[Path] = field(default_factory=list)
    software: dict[str, str] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        self.software = dict(software())

    @property
    def label(self) -> str:
        """The parameters the campaign runs, for captions and tables: ``paper-sim``, or
        ``paper-sim + l_ali=3.33`` with its changes."""
        return preset_label(self.preset, self.changes)

    def rebase(self, sc: Scenario) -> Scenario:
        """``sc`` on the campaign's preset with the campaign's changes. What the experiment
        chooses itself cannot be changed: the gains and the arena (every campaign's axes, with
        options of their own) and the parameters ``sc`` sets or schedules; changing one is a
        :class:`ValueError` that names it."""
        sc = sc.replace(preset=self.preset)
        if not self.changes:
            return sc
        own = set(CAMPAIGN_AXES) | set(sc.overrides()) | {e.param for e in sc.schedule}
        clash = sorted(own & set(self.changes))
        if clash:
            raise ValueError(f"--set {clash[0]}={self.changes[clash[0]]!r}: the {self.name} "
                             f"campaign chooses {', '.join(clash)} itself; --set may change any "
                             f"other parameter")
        return sc.with_params(**self.changes)

    def path(self, filename: str) -> Path:
        return self.out / filename

    def csv(self, filename: str, rows: Sequence[Mapping[str, Any]]) -> Path:
        p = write_csv(self.path(filename), rows)
        self.files.append(p)
        return p

    def json(self, filename: str, data: Any) -> Path:
        p = self.path(filename)
        p.write_text(json.dumps(_jsonable(data), indent=2, allow_nan=True) + "\n", encoding="utf-8")
        self.files.append(p)
        return p

    def figure(self, fig: plt.Figure, filename: str, text: str) -> Path:
        p = save_figure(fig, self.path(filename), text)
        self.files.append(p)
        return p

    def meta(self, *, seeds: Sequence[int], runs: int, agents: int | Sequence[int], preset: str,
             arena: bool | str, seeds_text: str | None = None, **extra: Any) -> Path:
        """Write ``meta.json``; call last, so that the wall time covers the whole experiment."""
        wall = time.perf_counter() - self.started
        data = {
            "experiment": self.name,
            "quick": self.quick,
            "seeds": seeds_text or seed_text(seeds),
            "seed_list": list(seeds),
            "runs": runs,
            "agents": agents,
            "preset": preset,
            "changes": dict(self.changes),
            "arena": arena,
            **self.software,
            "python": platform.python_version(),
            "machine": f"{platform.machine()} {platform.system()}",
            "wall_time_s": round(wall, 2),
            "ran_on": self.where,
            "command": command_line(self.argv),
            "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
            **extra,
        }
        return self.json("meta.json", data)


#: The campaigns that run on another preset (``--preset``) or with changed parameters
#: (``--set``), the ones the report's column of a variant's verdicts reads; the others compare on
#: paper-sim itself (tau, sim-to-real) or vary the parameters themselves
#: (sensitivity, whose ``--preset`` is its starting point).
ON_A_VARIANT: frozenset[str] = frozenset({"phase-diagram", "transect", "ramp", "switching",
                                          "intruder", "finite-size"})
#: What every campaign varies or chooses itself, with options of its own (``--arena``, the
#: experiments' grids): ``--set`` cannot change them.
CAMPAIGN_AXES: frozenset[str] = frozenset({"g_ali", "g_att", "arena"})


def preset_label(preset: str, changes: Mapping[str, Any]) -> str:
    """``paper-sim``, or ``paper-sim + l_ali=3.33, tau=1`` when parameters are changed from it."""
    if not changes:
        return preset
    return preset + " + " + ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                                      for k, v in sorted(changes.items()))


@functools.cache
def software() -> dict[str, str]:
    """What ran the campaign: flockz version, git commit of the work tree (with "+dirty" when it
    had uncommitted changes) and a hash of the compiled engine, which identifies the Rust code
    even when the work tree is not a git checkout."""
    import subprocess

    from flockz.model.identity import identity

    out = dict(identity())
    try:
        here = Path(flockz.__file__).resolve().parent
        commit = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=here,
                                capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        out["git_commit"] = commit + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        out["git_commit"] = "unknown"
    return out


# Hash the engine as this process loaded it (flockz imported flockz._core just before), so that a
# rebuild on disk during a long campaign is not credited with results the loaded engine computed.
software()


def command_line(argv: Sequence[str]) -> str:
    """The command as a user types it: ``flockz experiment ...``, whatever path or ``python -m``
    started the program (``argv[0]`` is the executable's absolute path under pip, or
    ``.../flockz/__main__.py`` under ``python -m flockz``)."""
    import shlex

    args = list(argv)
    if args and Path(args[0]).name in ("flockz", "__main__.py"):
        args[0] = "flockz"
    return " ".join(shlex.quote(a) for a in args)


def seed_text(seeds: Sequence[int]) -> str:
    """``0..99`` for a contiguous range, else the list."""
    s = list(seeds)
    if s and s == list(range(s[0], s[0] + len(s))):
        return f"{s[0]}..{s[-1]}" if len(s) > 1 else str(s[0])
    return ",".join(map(str, s))


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, Path):
        return str(x)
    return x


def leave_margins(fig: plt.Figure, fraction: float) -> None:
    """Keep ``fraction`` of the height free above and below a constrained-layout figure's axes (for
    its title and its caption)."""
    engine = fig.get_layout_engine()
    if not isinstance(engine, ConstrainedLayoutEngine):
        raise ValueError("leave_margins needs a figure made with constrained_layout=True")
    engine.set(rect=(0, fraction, 1, 1 - fraction))


def save_figure(fig: plt.Figure, path: Path, text: str) -> Path:
    """Save with the caption line (N, runs, preset, ...) under the axes, inside the image."""
    fig.text(0.5, 0.005, text, ha="center", va="bottom", fontsize=9, color="0.25", wrap=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_caption(n_agents: int | str, runs: int, preset: str, arena: bool, extra: str = "") -> str:
    """flockz.model.figures.caption plus the arena choice, which every campaign states."""
    where = "50-m arena" if arena else "unbounded space (no arena)"
    more = f"{where}; {extra}" if extra else where
    return caption(n_agents, runs, preset, more)  # type: ignore[arg-type]


def seeds_for(quick: bool, full: int, quick_n: int, given: int | None) -> list[int]:
    """Seeds 0..S-1: ``given`` if set, else the full or quick default."""
    n = given if given is not None else (quick_n if quick else full)
    if n < 1:
        raise ValueError("need at least one seed")
    return list(range(n))


def mean_sem(values: Iterable[float]) -> tuple[float, float, int]:
    """Mean, standard error and count, NaNs skipped."""
    a = np.array([float(v) for v in values], dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return math.nan, math.nan, 0
    sem = float(a.std(ddof=1) / math.sqrt(a.size)) if a.size > 1 else math.nan
    return float(a.mean()), sem, int(a.size)


def progress_iter(items: Sequence[Any], desc: str, enabled: bool) -> Iterable[Any]:
    """A tqdm bar (with its time-left estimate) over the chunks of a long campaign."""
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="chunk")
