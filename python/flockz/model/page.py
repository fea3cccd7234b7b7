"""A run as one self-contained web page: the swarm in 3D over time, and its P, D and d_min curves.

Plotly draws it; its JavaScript is written into the file (no network, no CDN), so the page opens
from disk in any browser. A time slider with play, pause and speeds moves the drones, their tails
and a cursor on the curves. ``flockz view`` writes it (docs/architecture.md, "The view").
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from flockz.model.batch import RunResult
from flockz.model.scene import arena_shape, drone_rgba

#: At most this many animation frames (a longer run is shown every n-th recorded tick).
MAX_FRAMES = 300
#: Seconds of past positions a tail shows, and the speed-ups the play buttons offer.
TAIL_SECONDS = 10.0
SPEEDS = (1, 4, 16)


_HOVER = "drone %{text}<br>x %{x} m<br>y %{y} m<br>z %{z} m<extra></extra>"


def _rgb(ident: int) -> str:
    r, g, b, _ = drone_rgba(ident)
    return f"rgb({round(255 * r)},{round(255 * g)},{round(255 * b)})"


def _round(a: np.ndarray) -> list[Any]:
    # Centimetres are plenty on a page, and they keep it small; NaN (tail separators) becomes null.
    return [None if not math.isfinite(x) else x for x in np.round(a, 2).tolist()]


def _tail(pos: np.ndarray, t: np.ndarray, k: int, i: int) -> tuple[list[Any], list[Any], list[Any]]:
    first = int(np.searchsorted(t, t[k] - TAIL_SECONDS - 1e-9))
    seg = pos[first: k + 1, i]  # (T, 3)
    return _round(seg[:, 0]), _round(seg[:, 1]), _round(seg[:, 2])


def build_figure(run: RunResult, *, title: str | None = None) -> Any:
    """The plotly figure of ``run`` (needs its ``t``, ``pos``, ``vel``, ``P``, ``D``, ``dmin``)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    s = run.series
    t = np.asarray(s["t"], dtype=float)
    pos = np.asarray(s["pos"], dtype=float)
    vel = np.asarray(s["vel"], dtype=float)
    if t.size < 2 or pos.ndim != 3:
        raise ValueError("a run of fewer than two recorded ticks has nothing to animate")
    n = pos.shape[1]
    curves = [("P", "polarization P"), ("D", "dispersion D (m)"), ("dmin", "d_min (m)")]
    fig = make_subplots(rows=3, cols=2, column_widths=[0.62, 0.38], horizontal_spacing=0.06,
                        vertical_spacing=0.08,
                        specs=[[{"type": "scene", "rowspan": 3}, {"type": "xy"}], [None, {"type": "xy"}],
                               [None, {"type": "xy"}]],
                        subplot_titles=("", *[label for _, label in curves]))
    colors = [_rgb(i) for i in range(n)]
    intruder = np.asarray(s.get("intruder_pos", np.full((t.size, 3), np.nan)), dtype=float)
    arena = arena_shape(run.scenario.params)

    # Static traces: the arena's wall at the floor, the altitude band's edges, the curves.
    if arena is not None:
        ang = np.linspace(0, 2 * math.pi, 73)
        for z, dash in ((0.0, "solid"), (arena.z_min, "dash"), (arena.z_max, "dash")):
            fig.add_trace(go.Scatter3d(x=_round(arena.radius * np.cos(ang)),
                                       y=_round(arena.radius * np.sin(ang)), z=[z] * ang.size,
                                       mode="lines", hoverinfo="skip", showlegend=False,
                                       line={"color": "rgb(140,150,170)", "width": 2, "dash": dash}),
                          row=1, col=1)
    for r, (name, label) in enumerate(curves, start=1):
        y = np.asarray(s[name], dtype=float)
        fig.add_trace(go.Scatter(x=_round(t), y=_round(y), mode="lines", name=label, showlegend=False,
                                 line={"color": "rgb(40,70,140)", "width": 1.5}), row=r, col=2)
    static = len(fig.data)

    stride = max(1, math.ceil(t.size / MAX_FRAMES))
    shown = list(range(0, t.size, stride))
    if shown[-1] != t.size - 1:
        shown.append(t.size - 1)
    lows = [float(np.nanmin(s[name])) for name, _ in curves]
    highs = [float(np.nanmax(s[name])) for name, _ in curves]

    def moving(k: int, full: bool) -> list[Any]:
        # A frame carries only what moves: the styles stay those of the first traces.
        head = pos[k] + 1.5 * vel[k]
        hx = np.stack([pos[k, :, 0], head[:, 0], np.full(n, np.nan)], axis=1).ravel()
        hy = np.stack([pos[k, :, 1], head[:, 1], np.full(n, np.nan)], axis=1).ravel()
        hz = np.stack([pos[k, :, 2], head[:, 2], np.full(n, np.nan)], axis=1).ravel()
        def style(**kw: Any) -> dict[str, Any]:
            return kw if full else {}

        out = []
        for i in range(n):
            tx, ty, tz = _tail(pos, t, k, i)
            out.append(go.Scatter3d(x=tx, y=ty, z=tz,
                                    **style(mode="lines", hoverinfo="skip", showlegend=False,
                                            line={"color": colors[i], "width": 3})))
        out += [
            go.Scatter3d(x=_round(hx), y=_round(hy), z=_round(hz),
                         **style(mode="lines", hoverinfo="skip", showlegend=False,
                                 line={"color": "rgb(60,60,60)", "width": 4})),
            go.Scatter3d(x=_round(pos[k, :, 0]), y=_round(pos[k, :, 1]), z=_round(pos[k, :, 2]),
                         **style(mode="markers+text", text=[str(i) for i in range(n)],
                                 textposition="top center", marker={"size": 5, "color": colors},
                                 showlegend=False, hovertemplate=_HOVER)),
            go.Scatter3d(x=_round(intruder[k:k + 1, 0]), y=_round(intruder[k:k + 1, 1]),
                         z=_round(intruder[k:k + 1, 2]),
                         **style(mode="markers", showlegend=False, hovertemplate="intruder<extra></extra>",
                                 marker={"size": 8, "color": "rgb(217,26,26)", "symbol": "diamond"})),
        ]
        for r in range(3):
            out.append(go.Scatter(x=[round(t[k], 2)] * 2, y=[lows[r], highs[r]],
                                  **style(mode="lines", showlegend=False, hoverinfo="skip",
                                          line={"color": "rgb(217,26,26)", "width": 1.5})))
        return out

    first = moving(shown[0], True)
    for trace in first[:-3]:
        fig.add_trace(trace, row=1, col=1)
    for r, trace in enumerate(first[-3:], start=1):
        fig.add_trace(trace, row=r, col=2)
    moving_ids = list(range(static, len(fig.data)))
    fig.frames = [go.Frame(name=f"{t[k]:.2f}", data=moving(k, False), traces=moving_ids) for k in shown]

    lo = np.nanmin(pos.reshape(-1, 3), axis=0)
    hi = np.nanmax(pos.reshape(-1, 3), axis=0)
    if arena is not None:
        lo = np.minimum(lo, [-arena.radius, -arena.radius, 0.0])
        hi = np.maximum(hi, [arena.radius, arena.radius, arena.z_max])
    span = np.maximum(hi - lo, 1.0)
    ratio = span / span.max()
    frame_s = float(t[shown[1]] - t[shown[0]]) if len(shown) > 1 else 1.0

    def play(speed: int) -> dict[str, Any]:
        ms = max(20, round(1000 * frame_s / speed))
        return {"label": f"\u25b6 {speed}x", "method": "animate",
                "args": [None, {"frame": {"duration": ms, "redraw": True}, "fromcurrent": True,
                                "transition": {"duration": 0}, "mode": "immediate"}]}

    pause = {"label": "\u275a\u275a pause", "method": "animate",
             "args": [[None], {"frame": {"duration": 0, "redraw": True}, "mode": "immediate",
                               "transition": {"duration": 0}}]}
    fig.update_layout(
        title=title or f"{run.scenario.name}: N = {n}, seed {run.seed}",
        height=760, margin={"l": 10, "r": 20, "t": 60, "b": 10}, paper_bgcolor="white",
        scene={"xaxis": {"title": "x (m)", "range": [lo[0], hi[0]]},
               "yaxis": {"title": "y (m)", "range": [lo[1], hi[1]]},
               "zaxis": {"title": "z (m)", "range": [lo[2], hi[2]]},
               "aspectmode": "manual",
               "aspectratio": {"x": ratio[0], "y": ratio[1], "z": max(ratio[2], 0.25)},
               "camera": {"eye": {"x": 1.3, "y": -1.3, "z": 0.9}}, "uirevision": "keep"},
        updatemenus=[{"type": "buttons", "direction": "left", "x": 0.0, "y": -0.02, "xanchor": "left",
                      "yanchor": "top", "pad": {"t": 4, "r": 6}, "showactive": False,
                      "buttons": [play(speed) for speed in SPEEDS] + [pause]}],
        sliders=[{"active": 0, "x": 0.3, "len": 0.7, "y": -0.02, "yanchor": "top",
                  "currentvalue": {"prefix": "t = ", "suffix": " s"},
                  "steps": [{"label": f"{t[k]:.1f}", "method": "animate",
                             "args": [[f"{t[k]:.2f}"], {"frame": {"duration": 0, "redraw": True},
                                                        "mode": "immediate", "transition": {"duration": 0}}]}
                            for k in shown]}],
    )
    for r in range(1, len(curves) + 1):
        fig.update_xaxes(title_text="t (s)" if r == 3 else None, row=r, col=2)
    return fig


def write_page(run: RunResult, path: str | Path, *, title: str | None = None) -> Path:
    """Write ``run`` as one self-contained HTML file at ``path`` (plotly's JavaScript inside)."""
    fig = build_figure(run, title=title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.write_html(str(path), include_plotlyjs=True, full_html=True, auto_play=False,
                   config={"displaylogo": False, "responsive": True})
    return path
