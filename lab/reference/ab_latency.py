"""Time the public CBFShield().filter and SafePolicy.default().act on the captured cases of one tree.

    python lab/reference/ab_latency.py CASES.pkl OUT.jsonl LABEL  # CASES.pkl: shield_reference.py capture
Shield: the 2,000 recorded views at 0/6/20 sensed objects (bench-shield sets, seed 0), each filtered once per
pass, 3 passes; act(): the same views as FlightObservations, int8 and fp32, 3,000 calls each.  p50/p99 in us.
"""

import gc
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from shield_reference import RenamedModules  # noqa: E402

from corridor_safe import FlightObservation, SafePolicy  # noqa: E402
from corridor_safe.shields import CBFShield  # noqa: E402


def stats(t):
    t = np.asarray(t) * 1e6
    return dict(p50_us=float(np.percentile(t, 50)), p99_us=float(np.percentile(t, 99)), calls=len(t))


def main(cases_path, out, label):
    with open(cases_path, "rb") as f:
        cases = RenamedModules(f).load()["cases"]
    rows = []
    gc.disable()
    for k in (0, 6, 20):
        views = [c for c in cases if c["source"] == f"views{k}"]
        shield = CBFShield()
        for c in views[:50]:
            shield.filter(
                c["pos"],
                c["vel"],
                c["a_nom"],
                c["route"],
                c["corridor"],
                c["obj_pos"],
                c["obj_vel"],
                c["coop"],
                c["mobile"],
            )
        times = []
        for _ in range(3):
            for c in views:
                t0 = time.perf_counter()
                shield.filter(
                    c["pos"],
                    c["vel"],
                    c["a_nom"],
                    c["route"],
                    c["corridor"],
                    c["obj_pos"],
                    c["obj_vel"],
                    c["coop"],
                    c["mobile"],
                )
                times.append(time.perf_counter() - t0)
        rows.append(dict(tree=label, target="shield", objects=k, **stats(times)))
        obs = [
            FlightObservation(
                c["pos"], c["vel"], c["route"], c["corridor"], c["obj_pos"], c["obj_vel"], c["coop"]
            )
            for c in views[:1000]
        ]
        for precision in ("int8", "fp32"):
            policy = SafePolicy.default(precision=precision)
            for o in obs[:50]:
                policy.act(o)
            times = []
            for i in range(3000):
                o = obs[i % len(obs)]
                t0 = time.perf_counter()
                policy.act(o)
                times.append(time.perf_counter() - t0)
            rows.append(dict(tree=label, target="act", precision=precision, objects=k, **stats(times)))
    gc.enable()
    with open(out, "a") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    for r in rows:
        print(r)


if __name__ == "__main__":
    main(*sys.argv[1:])
