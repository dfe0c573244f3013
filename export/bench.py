"""``corridor-safe bench act``: onboard latency of one UAV's control period, one thread.

Rows (each p50/p99/max over ``calls`` timed calls, cycling over recorded views with exactly 0, 6 or 20
sensed objects; see :func:`corridor_safe.shields.bench.record_views`):

* ``actor``: ``OnnxActor.beta_action`` on the encoded observation (fp32 and int8 files);
* ``shield``: ``CBFShield.filter`` on the actor's nominal command (rows, OSQP solve, re-check);
* ``act``: the whole ``SafePolicy.act`` (validate + encode + actor + shield), fp32 and int8.

Nothing else runs in the process while timing; the CPU model and the thread count are recorded.  This
module needs only numpy, onnxruntime and osqp (no torch).
"""

from __future__ import annotations

import gc
import time

import numpy as np
from corridor_safe.shields import CBFShield, mobile_flags
from corridor_safe.shields.bench import record_views

from corridor_safe.runtime.bench import cpu_name
from corridor_safe.runtime.onnx_actor import OnnxActor
from corridor_safe.runtime.policy import FlightObservation, SafePolicy, encode_flight

__all__ = ["bench_act", "view_observation"]


def view_observation(view: dict) -> FlightObservation:
    """The flight-software view of a recorded shield-bench view."""
    return FlightObservation(
        view["pos"],
        view["vel"],
        view["route"],
        view["corridor"],
        view["obj_pos"],
        view["obj_vel"],
        view["coop"],
    )


def _stats(times_us: list[float]) -> dict:
    t = np.asarray(times_us)
    return {
        "p50_us": float(np.percentile(t, 50)),
        "p99_us": float(np.percentile(t, 99)),
        "max_us": float(t.max()),
        "mean_us": float(t.mean()),
    }


def _timed(fn, items, calls: int, warmup: int = 50) -> list[float]:
    for i in range(warmup):
        fn(items[i % len(items)])
    out = []
    gc.disable()  # a collection inside a timed call is real but not the code under test; counted apart
    try:
        for i in range(calls):
            item = items[i % len(items)]
            t0 = time.perf_counter()
            fn(item)
            out.append((time.perf_counter() - t0) * 1e6)
    finally:
        gc.enable()
    return out


def bench_act(
    models: dict[str, str],
    objects=(0, 6, 20),
    calls: int = 10_000,
    views: int = 1000,
    threads: int = 1,
    seed: int = 0,
) -> list[dict]:
    """One record per (target, precision, objects); ``models`` maps a precision label ("fp32", "int8") to
    an ONNX file."""
    actors = {label: OnnxActor(path, threads=threads) for label, path in models.items()}
    records = []
    for k in objects:
        sample = record_views(k, views, seed)
        observations = [view_observation(v) for v in sample]
        base = {
            "objects": k,
            "calls": calls,
            "distinct_views": len(sample),
            "threads": threads,
            "cpu": cpu_name(),
        }
        for label, actor in actors.items():
            encoded = [encode_flight(o, actor.object_capacity) for o in observations]
            records.append(
                {
                    "target": "actor",
                    "precision": label,
                    "model": str(actor.path),
                    **_stats(_timed(actor.beta_action, encoded, calls)),
                    **base,
                }
            )
        shield = CBFShield()
        policy = SafePolicy(next(iter(actors.values())), shield)
        nominals = [policy.act(o).nominal for o in observations]
        items = list(zip(observations, nominals))

        def shield_call(item, shield=shield):
            o, a = item
            shield.filter(
                o.position,
                o.velocity,
                a,
                o.route,
                o.corridor_index,
                o.objects_position,
                o.objects_velocity,
                o.objects_cooperative,
                mobile_flags(o.objects_velocity, o.objects_cooperative),
            )

        records.append(
            {
                "target": "shield",
                "precision": "-",
                "model": "-",
                **_stats(_timed(shield_call, items, calls)),
                **base,
            }
        )
        for label, actor in actors.items():
            policy = SafePolicy(actor, CBFShield())
            records.append(
                {
                    "target": "act",
                    "precision": label,
                    "model": str(actor.path),
                    **_stats(_timed(policy.act, observations, calls)),
                    **base,
                }
            )
    return records
