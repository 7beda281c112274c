#!/usr/bin/env python3
"""What ``--live`` costs per tick: CPU µs per control tick of an in-process run, unwatched and watched.

Four configurations of the same run (``aic`` on ``pick_and_place``, ideal plant, lockstep, 1 kHz), each the
median of ``--repeat`` runs in this one process (warm numba cache, one warm-up run first):

- ``plain``: ``panda-bench run --engine inprocess`` (1000-tick blocks);
- ``small_blocks``: the 10-tick blocks a watched run writes (``--pace 1000``: never ahead, never sleeps);
- ``live_no_client``: ``--live``, nobody connected (the messages are built, the server drops them);
- ``live_one_client``: ``--live`` with one Foxglove WebSocket client (another process) subscribed to every
  channel.

CPU time is the process's (every thread, the server's included) over the engine loop, divided by the
ticks; the ratio is to ``plain`` of the same run, so it holds across machines.
Usage: ``python test/perf/bench_live.py [--duration S] [--repeat N]``.
"""
from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench_physics import machine_facts  # noqa: E402

sys.path.insert(0, str(REPO / "tools"))
from live_watch import watch  # noqa: E402

from panda_bench_sim.contract.bag_format import has_ground_truth  # noqa: E402
from panda_bench_tasks.engine import run_inprocess  # noqa: E402
from panda_bench_tasks.live import LiveView  # noqa: E402
from panda_bench_tasks.run_model import RunSpec, prepare  # noqa: E402


class _Client:
    """A Foxglove WebSocket client in a process of its own (so its CPU is not the run's), subscribed to every
    channel, counting what it receives."""

    def __init__(self, url: str):
        self.proc = subprocess.Popen([sys.executable, __file__, "--client", url], stdout=subprocess.PIPE, text=True)
        self.received = 0

    def wait_subscribed(self, timeout: float) -> bool:
        line = self.proc.stdout.readline()  # "subscribed" once it has asked for every channel
        return line.strip() == "subscribed"

    def close(self) -> None:
        out, _ = self.proc.communicate(timeout=30)  # it ends when the server closes the connection
        self.received = int(out.split()[-1]) if out.split() else 0


def _client_main(url: str) -> None:
    watched = watch(url, 600.0, on_subscribed=lambda: print("subscribed", flush=True))
    print(sum(len(m) for m in watched.messages.values()) + len(watched.times), flush=True)


def one_run(out: Path, k: int, duration: float, how: str) -> dict:
    spec = RunSpec("aic", "pick_and_place", out=out, name=f"{how}-{k}", duration=duration, engine="inprocess",
                   quiet=True, pace=1000.0 if how == "small_blocks" else 0.0)
    config = prepare(spec)
    live = client = None
    if how.startswith("live"):
        live = LiveView(0, truth=has_ground_truth(config), name=spec.run_name)
        if how == "live_one_client":
            client = _Client(live.url)
            if not client.wait_subscribed(20):
                raise RuntimeError("the client did not subscribe")
            time.sleep(0.3)  # the server has taken the subscriptions
    try:
        result = run_inprocess(spec, config, live)
    finally:
        if live is not None:
            time.sleep(0.3)  # let the server hand the last messages over before it stops
            live.close()
        if client is not None:
            client.close()
    ticks = round(result.sim_time_s * 1000)
    row = {"cpu_us_per_tick": result.run_cpu_s / ticks * 1e6, "wall_us_per_tick": result.run_wall_s / ticks * 1e6}
    if live is not None:
        row["messages_sent"] = sum(live.sent.values())
    if client is not None:
        row["messages_received"] = client.received
    return row


def measure(duration: float = 10.0, repeat: int = 3) -> dict:
    work = Path(tempfile.mkdtemp(prefix="panda_bench_live_"))
    hows = ("plain", "small_blocks", "live_no_client", "live_one_client")
    try:
        one_run(work, -1, min(duration, 1.0), "live_one_client")  # warm-up: numba cache, foxglove, websockets
        rows = {how: [one_run(work, k, duration, how) for k in range(repeat)] for how in hows}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    median = {how: {key: statistics.median(r[key] for r in runs) for key in runs[0]} for how, runs in rows.items()}
    base = median["plain"]["cpu_us_per_tick"]
    for how in hows:
        median[how]["cpu_ratio_to_plain"] = median[how]["cpu_us_per_tick"] / base
        median[how]["extra_cpu_us_per_tick"] = median[how]["cpu_us_per_tick"] - base
    return {"machine": machine_facts(), "run": f"aic, pick_and_place, {duration:g} s sim, inprocess, lockstep 1 kHz",
            "repeat": repeat, "median": median}


def main(argv=None) -> dict:
    if argv is None and sys.argv[1:2] == ["--client"]:  # the client process of a live_one_client run
        _client_main(sys.argv[2])
        return {}
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="sim seconds per run (default 10)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per configuration (default 3; the median)")
    args = parser.parse_args(argv)
    figures = measure(args.duration, args.repeat)
    print(f"machine: {figures['machine']}")
    print_figures(figures)
    return figures


def print_figures(figures: dict) -> None:
    print(f"\n(g) --live: CPU per tick of {figures['run']}; median of {figures['repeat']}")
    print(f"  {'configuration':18s} {'CPU µs/tick':>12s} {'extra':>8s} {'ratio':>6s} {'wall µs/tick':>13s} "
          f"{'sent':>6s} {'received':>9s}")
    for how, row in figures["median"].items():
        print(f"  {how:18s} {row['cpu_us_per_tick']:12.2f} {row['extra_cpu_us_per_tick']:8.2f} "
              f"{row['cpu_ratio_to_plain']:6.3f} {row['wall_us_per_tick']:13.2f} "
              f"{row.get('messages_sent', 0):6.0f} {row.get('messages_received', 0):9.0f}")


if __name__ == "__main__":
    main()
