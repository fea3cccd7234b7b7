"""The one reader of logs and saved runs for every command, with one set of clear errors.

:func:`open_log` checks that a file is a readable MCAP log holding messages (not missing, not
something else, not empty) and summarises it; :func:`load_run` turns an ``.mcap`` log or an
``.npz`` of :meth:`~flockz.model.batch.RunResult.save` into a run (:func:`load_npz`, and
:func:`flockz.logs.runlog.load_run` for either kind), or raises :class:`LogError` with a sentence a
user can act on. ``flockz analyze``, ``movie`` and ``replay`` all read through
here, and exit with :attr:`LogError.exit_code` on such a file.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from flockz.exitcodes import EXIT_USAGE
from flockz.logs import mcap as mcaplog
from flockz.model import metrics
from flockz.model.analysis import resample_log
from flockz.model.batch import RunResult
from flockz.model.scenario import ScenarioError

MCAP_MAGIC = b"\x89MCAP0\r\n"


class LogError(Exception):
    """A file that holds nothing usable: missing, not a log, empty, or not a flockz run."""

    exit_code = EXIT_USAGE


def open_log(path: str | Path) -> mcaplog.LogSummary:
    """The summary of the MCAP log at ``path``; :class:`LogError` unless it holds messages.

    A truncated log (the writer did not finish) is accepted with ``truncated=True``: what was
    written before the cut is readable.
    """
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    with path.open("rb") as fh:
        head = fh.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise LogError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
    summary = mcaplog.summarize_log(path)
    if summary.message_count == 0:
        why = f" (truncated: {summary.error})" if summary.truncated and summary.error else ""
        raise LogError(f"{path}: an MCAP file with no message{why}")
    return summary


def load_npz(path: str | Path) -> RunResult:
    """A run saved by :meth:`RunResult.save`; :class:`LogError` for any other file."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    try:
        return RunResult.load(path)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise LogError(f"{path}: not a flockz run (.npz of RunResult.save): {exc}") from None
    except KeyError as exc:
        raise LogError(f"{path}: not a flockz run: an .npz without the field {exc}") from None
    except ScenarioError as exc:
        raise LogError(f"{path}: its scenario does not load: {exc}") from None


# --- tracks of a log, as the paper's field analysis reads them -----------------------------------

Float = np.ndarray


def read_mcap_tracks(path: str | Path, *, reader: Callable[..., Iterable[Any]] | None = None
                     ) -> tuple[dict[int, tuple[Float, Float]], dict[str, Any]]:
    """Per-vehicle telemetry of an MCAP log: ``{id: (t (T,), pos (T, 3))}`` and extras.

    Extras: ``intruder`` -> (t, pos) of intruder 0 when the log has one, ``swarm`` -> the swarm
    name. Uses :func:`flockz.logs.mcap.read_log`; topics ``flockz/<swarm>/vehicle/<id>/telemetry``
    (any topic whose last element is ``telemetry``) and ``.../intruder/<k>``.
    """
    if reader is None:
        reader = mcaplog.read_log
    raw: dict[int, list[tuple[float, list[float]]]] = {}
    intr: list[tuple[float, list[float]]] = []
    swarm = ""
    for topic, _log_ns, _pub_ns, msg in reader(path):
        parts = topic.split("/")
        if parts[-1] == "telemetry" and "pos" in msg:
            swarm = parts[1] if len(parts) > 1 else swarm
            raw.setdefault(int(msg["id"]), []).append((float(msg["t"]), list(msg["pos"])))
        elif "intruder" in parts and "pos" in msg and msg.get("active", True):
            intr.append((float(msg["t"]), list(msg["pos"])))
    tracks = {i: (np.array([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=float))
              for i, rows in sorted(raw.items())}
    extras: dict[str, Any] = {"swarm": swarm}
    if intr:
        extras["intruder"] = (np.array([r[0] for r in intr]),
                              np.array([r[1] for r in intr], dtype=float))
    return tracks, extras


def analyze_log(path: str | Path, *, rate: float = 10.0, t_skip: float = 60.0,
                d_col: float = 0.5, sg_window: float = 2.0) -> dict[str, Any]:
    """Metrics of an MCAP log computed as the paper computed its field metrics.

    Telemetry (1 Hz in the field preset) is resampled at ``rate`` Hz by :func:`resample_log`
    (Akima + Savitzky-Golay velocities), then summarised by :func:`flockz.model.metrics.summarize`
    after ``t_skip``. Returns the summary plus ``rate``, ``raw_rate`` (median telemetry rate),
    ``agents`` and the resampled arrays under ``t``, ``pos``, ``vel``.
    """
    tracks, _extras = read_mcap_tracks(path)
    if len(tracks) < 2:
        raise ValueError(f"{path}: fewer than two vehicles with telemetry")
    res = resample_log([tr[0] for tr in tracks.values()], [tr[1] for tr in tracks.values()],
                       rate, sg_window=sg_window)
    t0 = float(min(tr[0].min() for tr in tracks.values()))
    summary: dict[str, Any] = metrics.summarize(res.t - t0, res.pos, res.vel, t_skip=t_skip,
                                                d_col=d_col)
    raw_dt = float(np.median(np.concatenate([np.diff(np.sort(tr[0])) for tr in tracks.values()])))
    summary.update(rate=rate, raw_rate=1.0 / raw_dt if raw_dt > 0 else math.nan,
                   t=res.t, pos=res.pos, vel=res.vel)
    return summary
