"""One SafePolicy per thread: policies in different threads share only the route memo (read-only entries,
kept with their corridors), and each thread gets exactly the answers it gets alone."""

import threading

import numpy as np

from corridor_safe import FlightObservation, SafePolicy
from corridor_safe.core.geometry import Route


def flights(seed: int, count: int = 40) -> list[FlightObservation]:
    """Observations on fresh routes (more than the memo holds, so entries are evicted while others read)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        route = Route.generate("cttc", 0.5, rng)
        point, tangent = route[0].point_at(1.0)
        out.append(
            FlightObservation(point, 0.8 * tangent, route, 0, point + [[0.0, 0.0, 2.0]], [[0, 0, 0]], [False])
        )
    return out


def answers(policy: SafePolicy, observations) -> list[tuple]:
    return [(a.accel.tobytes(), a.status) for a in map(policy.act, observations)]


def test_policies_in_threads_answer_as_each_does_alone():
    work = [flights(seed) for seed in range(4)]
    alone = [answers(SafePolicy.scripted(), w) for w in work]
    results: dict[int, list] = {}

    def run(i: int) -> None:
        policy = SafePolicy.scripted()
        results[i] = [answers(policy, work[i]) for _ in range(5)]

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(work))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, runs in results.items():
        assert all(r == alone[i] for r in runs), i
    assert len(results) == len(work)
