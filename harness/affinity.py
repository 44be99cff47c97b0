"""CPU placement for realtime runs: the plant's loop gets a CPU of its own.

A realtime bench runs its model on a dedicated core. Here the best we can do
without privileges is CPU affinity: the loop's thread on the last CPU this
process may use, a controller process the bench starts on the others. On this
2-core build machine that cut the 1 kHz run's p99 tick lateness by about ten
(benchmarks/README.md). With a single CPU nothing is pinned.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass


@dataclass(frozen=True)
class CpuPlan:
    plant: frozenset[int]
    controller: frozenset[int]


def plan_cpus() -> CpuPlan | None:
    """Split the CPUs this process may use; None if there is only one, or no affinity (not Linux)."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None
    return CpuPlan(plant=frozenset(cpus[-1:]), controller=frozenset(cpus[:-1]))


@contextmanager
def pinned(cpus: frozenset[int] | None) -> Iterator[None]:
    """Run the calling thread on ``cpus`` (if any) for the duration of the block."""
    if not cpus:
        yield
        return
    previous = os.sched_getaffinity(0)
    os.sched_setaffinity(0, cpus)
    try:
        yield
    finally:
        os.sched_setaffinity(0, previous)
