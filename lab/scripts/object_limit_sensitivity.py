"""How the shipped policy's action changes as its farthest sensed objects are dropped: the basis of the
manifest's ``object_capacity`` (the nearest sensed objects the model is given).

Views are recorded from seeded simulated flights under the scripted controller and the shield
(``corridor_safe.runtime.bench.record_views``: 36 UAVs on ``cttcttc`` with NCFOs) with at least ``--min``
sensed objects, each kept to its nearest ``--min``.  For each view the model's acceleration (local frame,
m/s^2, paper Eq. 12 of the Beta mean) with those objects is compared with the one given only the nearest
K; printed per K: the median,
99th percentile and largest |difference| over the views, and the share of views changed by more than
1e-3 m/s^2.

    python lab/scripts/object_limit_sensitivity.py --views 300 --min 12 --precision int8
"""

from __future__ import annotations

import argparse

import numpy as np

from corridor_safe.core.kinematics import policy_action_to_local_accel
from corridor_safe.runtime.bench import record_views, view_observation
from corridor_safe.runtime.flight import encode_flight
from corridor_safe.runtime.shipped import load_shipped_actor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=300)
    parser.add_argument("--min", type=int, default=12, help="sensed objects a view has at least")
    parser.add_argument("--precision", default="int8", choices=["int8", "fp32"])
    parser.add_argument("--uavs", type=int, default=36)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    actor = load_shipped_actor(args.precision)
    actor.object_limit = None  # every sensed object is the reference
    views = record_views(args.min, args.views, args.seed, uavs=args.uavs)
    encoded = [encode_flight(view_observation(v)) for v in views]
    full = np.array([policy_action_to_local_accel(actor.beta_action(e)) for e in encoded])
    print(f"{len(views)} views with >= {args.min} sensed objects ({args.precision}); |da| in m/s^2")
    for k in range(0, args.min + 1):
        cut = []
        for e in encoded:
            trimmed = type(e)(e.self_state, e.corridors, e.corridor_valid, e.objects[:k], e.object_valid[:k])
            cut.append(policy_action_to_local_accel(actor.beta_action(trimmed)))
        diff = np.linalg.norm(np.array(cut) - full, axis=1)
        p50, p99 = np.percentile(diff, [50, 99])
        print(
            f"nearest {k:3d}: median {p50:.2e}  p99 {p99:.2e}  max {diff.max():.2e}  "
            f"changed > 1e-3: {np.mean(diff > 1e-3):6.1%}"
        )


if __name__ == "__main__":
    main()
