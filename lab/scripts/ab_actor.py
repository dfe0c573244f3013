"""Actor latency of two ONNX files, measured together in one process.

    python lab/scripts/ab_actor.py A.onnx B.onnx [--calls 3000] [--json F]

Both ``OnnxActor`` sessions (one thread) run the same encoded views of ``bench act``
(``corridor_safe.runtime.bench.record_views``, 0/6/20 sensed objects), interleaved call by call, so
machine-speed drift hits both alike; the outputs are compared too.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

from corridor_safe.runtime.bench import cpu_name, machine_speed, record_views, view_observation
from corridor_safe.runtime.flight import encode_flight
from corridor_safe.runtime.onnx_actor import OnnxActor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    parser.add_argument("--calls", type=int, default=3000)
    parser.add_argument("--views", type=int, default=300)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    actors = {"a": OnnxActor(args.a), "b": OnnxActor(args.b)}
    rows = []
    for k in (0, 6, 20):
        encoded = [encode_flight(view_observation(v), None) for v in record_views(k, args.views, 0)]
        diff = max(
            float(np.abs(actors["a"].beta_action(e) - actors["b"].beta_action(e)).max()) for e in encoded
        )
        times = {"a": [], "b": []}
        for i in range(args.calls):
            e = encoded[i % len(encoded)]
            for name in ("a", "b") if i % 2 else ("b", "a"):
                t0 = time.perf_counter()
                actors[name].beta_action(e)
                times[name].append((time.perf_counter() - t0) * 1e6)
        for name, path in (("a", args.a), ("b", args.b)):
            t = np.asarray(times[name])
            rows.append(
                {
                    "objects": k,
                    "model": str(path),
                    "p50_us": float(np.percentile(t, 50)),
                    "p99_us": float(np.percentile(t, 99)),
                    "max_action_diff": diff,
                }
            )
            print(
                f"{k:2d} objects  {path.name:28s} p50 {rows[-1]['p50_us']:7.0f} us"
                f"  p99 {rows[-1]['p99_us']:7.0f} us"
                f"  (max |action a - b| {diff:.2e})"
            )
    if args.json:
        args.json.write_text(
            json.dumps(
                {"cpu": cpu_name(), "machine_speed": machine_speed(), "calls": args.calls, "rows": rows},
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
