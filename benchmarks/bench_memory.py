"""Memory of a sweep of pick and place runs in one process: it must stay flat.

Runs ``--runs`` short pick and places (``model="true"``, the seeded sweep of
``bench_task.py``) one after the other in this process and prints, after each, the
resident set size (VmRSS from /proc/self/status), its peak (VmHWM) and the PyBullet
clients still connected. Beside it, as the baseline, the same number of bare
set-ups (the simulator, the collision checker and the arm model of one run, created
and closed): the growth a run cannot avoid is whatever that loop shows.

    python benchmarks/bench_memory.py [--runs 20]
"""

from __future__ import annotations

import argparse
import gc
import time

import pybullet as p
import torch
from _record import add_record_option, record
from bench_task import sweep  # a sibling script

from pandalab import collision, task
from pandalab.dynamics import PandaModel
from pandalab.sim import PandaSim


def rss_mb(field: str = "VmRSS") -> float:
    """Resident set size (or its peak, ``VmHWM``) of this process [MB]."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"no {field} in /proc/self/status")


def connected_clients(bound: int = 64) -> int:
    """PyBullet physics clients connected in this process (ids below ``bound``)."""
    return sum(p.getConnectionInfo(i)["isConnected"] for i in range(bound))


def bare_setups(n: int) -> list[float]:
    """RSS after each of ``n`` create-and-close cycles of one run's three clients."""
    out = []
    for _ in range(n):
        with PandaSim(), collision.CollisionChecker(), PandaModel():
            pass
        gc.collect()
        out.append(rss_mb())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    add_record_option(parser)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"after imports: RSS {rss_mb():.1f} MB, {connected_clients()} clients connected")
    rss = []
    for k, (xy, mass, seed) in enumerate(sweep(args.runs)):
        start = time.perf_counter()
        result = task.pick_and_place(xy, mass, seed=seed, model="true")
        gc.collect()
        rss.append(rss_mb())
        print(f"run {k + 1:2d}: {'ok  ' if result.success else 'FAIL'} "
              f"{time.perf_counter() - start:5.1f} s wall, RSS {rss[-1]:7.1f} MB "
              f"(peak {rss_mb('VmHWM'):7.1f}), {connected_clients()} clients connected",
              flush=True)
    baseline = bare_setups(args.runs)
    half = len(rss) // 2
    print(f"pick and place: RSS after run 1 {rss[0]:.1f} MB, after run {len(rss)} "
          f"{rss[-1]:.1f} MB: {rss[-1] - rss[0]:+.1f} MB in all, "
          f"{(rss[-1] - rss[half]) / max(1, len(rss) - 1 - half):+.2f} MB per run over the "
          f"second half")
    print(f"baseline (bare set-ups): {baseline[0]:.1f} -> {baseline[-1]:.1f} MB: "
          f"{baseline[-1] - baseline[0]:+.1f} MB over {len(baseline)} cycles")
    if args.record:
        record("bench_memory", {
            "pick_and_place_rss_mb": {"after_run_1": rss[0], "after_last_run": rss[-1],
                                      "growth": rss[-1] - rss[0],
                                      "peak": rss_mb("VmHWM")},
            "bare_setups_rss_mb": {"first": baseline[0], "last": baseline[-1],
                                   "growth": baseline[-1] - baseline[0]}},
               options=vars(args), peers={"bare set-ups": "the same clients created and closed"})


if __name__ == "__main__":
    main()
