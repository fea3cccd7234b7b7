"""``flockz soak``: a long realtime flight under bad links, watched for leaks and lost messages.

N agent processes in realtime with Bernoulli loss and a fixed latency on every link, recorded to
MCAP. While the swarm flies, the resident memory of every live process is sampled; at the end the
soak reports missed ticks, memory growth per process (from its first sample after the warm-up to
its last sample taken while it was alive), messages recorded against messages sent, and
collisions. It fails if any process grew by more than the allowed fraction, if any process has
no such pair of samples, or if the recorder lost anything. An operator's check, not a CI test.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import threading
import time
from pathlib import Path
from typing import Any

from flockz.exitcodes import EXIT_FAILED, EXIT_OK
from flockz.logs.mcap import log_parts
from flockz.runtime.launcher import Swarm, SwarmSpec, check_recording

#: Seconds of flight before the memory baseline is taken: imports, Zenoh buffers and the first
#: peers' slots settle first.
WARM_UP = 60.0
SAMPLE_EVERY = 10.0


def _sample(swarm: Swarm) -> dict[str, float]:
    """Resident memory (MB) of every child still alive: an exited child (gone, or a zombie not
    yet reaped, whose memory reads as 0) has no sample."""
    import psutil

    out = {}
    for name, child in swarm.children.items():
        with contextlib.suppress(psutil.Error):
            proc = psutil.Process(child.pid)
            if proc.status() == psutil.STATUS_ZOMBIE:
                continue
            rss = proc.memory_info().rss
            if rss > 0:
                out[name] = rss / 2**20
    return out


def memory_growth(samples: list[tuple[float, dict[str, float]]], warm_up: float
                  ) -> tuple[dict[str, float], dict[str, float], dict[str, float], list[str]]:
    """Growth per process from its first sample at or after ``warm_up`` to its last sample.

    Returns (growth fraction, baseline MB, final MB, processes without a valid pair): a process
    needs a baseline and a later final sample, both positive.
    """
    names = sorted({name for _, s in samples for name in s})
    growth, baseline, final, invalid = {}, {}, {}, []
    for name in names:
        seen = [(t, s[name]) for t, s in samples if name in s and s[name] > 0]
        after = [(t, mb) for t, mb in seen if t >= warm_up]
        if len(after) < 2:
            invalid.append(name)
            continue
        (_, first), (_, last) = after[0], after[-1]
        baseline[name], final[name] = first, last
        growth[name] = (last - first) / first
    return growth, baseline, final, invalid


def soak(agents: int, minutes: float, loss: float, latency: float, workdir: Path, seed: int = 0,
         max_growth: float = 0.20, scenario: str = "demo",
         split_minutes: float | None = 10.0) -> dict[str, Any]:
    """Fly and measure; returns the report (see the module docstring)."""
    from flockz.model.options import load_scenario

    duration = minutes * 60.0
    sc = load_scenario(scenario).replace(agents=agents, duration=duration, name=f"soak-{agents}")
    sc = sc.with_params(loss_model="bernoulli", p_loss=loss, l0=latency, jitter=0.0)
    record = workdir / f"{sc.name}.mcap"
    spec = SwarmSpec(scenario=sc, workdir=workdir, seed=seed, clock="realtime", record=record,
                     status=True, timeout=duration + 900.0, sim_args=["--wait", "600"],
                     agent_args=["--wait", "600"],
                     recorder_args=[] if split_minutes is None else ["--split-minutes", repr(split_minutes)])
    samples: list[tuple[float, dict[str, float]]] = []
    stop = threading.Event()
    with Swarm(spec) as swarm:
        swarm.start()
        if not swarm.wait_until(lambda st: st.state == "running", 600.0):
            swarm.stop(graceful=False)
            return {"ok": False, "reason": "the agents did not all come up"}
        started = time.monotonic()

        def sampler() -> None:
            while not stop.wait(SAMPLE_EVERY):
                samples.append((time.monotonic() - started, _sample(swarm)))

        thread = threading.Thread(target=sampler, daemon=True)
        thread.start()
        outcome = swarm.wait()
        stop.set()
        thread.join()
    if outcome.result is None or outcome.sim_stats is None:
        return {"ok": False, "reason": outcome.reason}
    growth, baseline, final, invalid = memory_growth(samples, min(WARM_UP, duration / 4))
    invalid += sorted(set(swarm.children) - set(growth) - set(invalid))
    check = check_recording(record, [outcome.sim_stats, *outcome.agent_stats.values()])
    sim = outcome.sim_stats
    worst = max(growth.items(), key=lambda kv: kv[1], default=("none", 0.0))
    report = {
        "ok": True,
        "agents": agents,
        "minutes": minutes,
        "p_loss": loss,
        "latency_s": latency,
        "sim_s": sim.get("sim_s"),
        "missed_ticks": sim.get("missed_total"),
        "agent_ticks": sim.get("ticks", 0) * agents,
        "missed_fraction": sim.get("missed_fraction"),
        "memory_samples": len(samples),
        "rss_mb_baseline": baseline,
        "rss_mb_final": final,
        "growth": growth,
        "worst_growth": {"process": worst[0], "fraction": worst[1]},
        "unsampled": invalid,
        "recorded": sum(check.recorded.values()),
        "published": check.total_published,
        "missing": check.missing,
        "collisions": outcome.result.summary["collisions"],
        "mean_p": outcome.result.summary["mean_p"],
        "min_dmin": outcome.result.summary["min_dmin"],
        "record_files": [str(part) for part in log_parts(record)],
    }
    report["passed"] = bool(check.lossless and worst[1] <= max_growth and not invalid)
    return report


def format_report(r: dict[str, Any]) -> str:
    if not r.get("ok"):
        return f"soak failed to fly: {r.get('reason')}"
    w = r["worst_growth"]
    lines = [
        f"soak: {r['agents']} agents, {r['minutes']:g} min realtime, loss {r['p_loss']:g}, "
        f"latency {1000 * r['latency_s']:.0f} ms",
        f"  missed ticks                  {r['missed_ticks']} of {r['agent_ticks']} agent-ticks "
        f"({100 * (r['missed_fraction'] or 0):.2f} %)",
        f"  memory growth, worst process  {100 * w['fraction']:+.1f} % ({w['process']}), "
        f"{r['memory_samples']} samples"
        + (f"  NO VALID PAIR OF SAMPLES for {r['unsampled']}" if r.get("unsampled") else ""),
        f"  messages recorded / sent      {r['recorded']} / {r['published']}"
        + ("" if not r["missing"] else f"  MISSING {r['missing']}")
        + f" in {len(r.get('record_files', [])) or 1} file(s)",
        f"  collisions (ticks d_min<d_col) {r['collisions']}, mean P {r['mean_p']:.3f}, "
        f"smallest d_min {r['min_dmin']:.2f} m",
        f"  verdict                       {'passed' if r['passed'] else 'FAILED'}",
    ]
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--agents", type=int, default=20, help="agent processes (default 20)")
    p.add_argument("--minutes", type=float, default=30.0, help="minutes of realtime flight (default 30)")
    p.add_argument("--loss", type=float, default=0.10, help="Bernoulli loss on every link (default 0.10)")
    p.add_argument("--latency", type=float, default=0.200, help="latency L0 of every link, s (default 0.2)")
    p.add_argument("--max-growth", type=float, default=0.20,
                   help="largest allowed memory growth of any process, as a fraction (default 0.20)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--split-minutes", type=float, default=10.0,
                   help="the recorder starts a new MCAP file this often (default 10; 0: one file)")
    p.add_argument("--out", default="out/soak", help="directory for logs, the MCAP file and soak.json")


def main(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = soak(args.agents, args.minutes, args.loss, args.latency, out, seed=args.seed,
                  max_growth=args.max_growth, split_minutes=args.split_minutes or None)
    (out / "soak.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    print(format_report(report))
    print(f"wrote {out / 'soak.json'}")
    return EXIT_OK if report.get("passed") else EXIT_FAILED
