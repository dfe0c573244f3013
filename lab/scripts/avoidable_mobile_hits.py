"""What precedes each avoidable mobile-NCFO hit under the shield (issue 16, item 4).

Flies seeded batches through ``corridor_safe.runtime.evaluation.run_batch`` with the default shield and
prints one line per hit the evaluator counts as avoidable (sensed for 3 steps or more, no faster than
v_max): the NCFO's speed, whether its velocity changed over the last four steps (a waypoint turn: the
constant-velocity prediction the shield uses was wrong), and the UAV's shield statuses and speeds over the
last five steps; then the counts of straight and turned approaches.  (A hit of another UAV in the same
step that was unavoidable may be listed too: the line is per collision of the step.)

    python lab/scripts/avoidable_mobile_hits.py --controller default --uavs 36 --batches 6
"""

from __future__ import annotations

import argparse
from collections import Counter, deque

import numpy as np

from corridor_safe.core.env import COLLIDED_NCFO
from corridor_safe.runtime.controllers import BUILT_IN_CONTROLLERS, controller_factory
from corridor_safe.runtime.evaluation import ncfo_in_step_distances, run_batch
from corridor_safe.shields import STATUSES, CBFShield


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="default", choices=BUILT_IN_CONTROLLERS)
    parser.add_argument("--path", default="cttcttc")
    parser.add_argument("--uavs", type=int, default=36)
    parser.add_argument("--batches", type=int, default=6, help="batches of 10 episodes")
    parser.add_argument("--seed", type=int, default=1000, help="episode seeds seed, seed + 1, ...")
    args = parser.parse_args()
    approaches: Counter = Counter()
    for b in range(args.batches):
        history: deque = deque(maxlen=5)
        counted = [0]

        def on_step(env, rec, b=b, history=history, counted=counted):
            status = None if rec.shielded is None else rec.shielded.status.copy()
            history.append((rec.ncfo_vel.copy(), status, rec.vel.copy()))
            if rec.hits.mobile_avoidable == counted[0]:
                return
            counted[0] = rec.hits.mobile_avoidable
            for e, m in zip(*np.nonzero(rec.event == COLLIDED_NCFO)):
                distances = ncfo_in_step_distances(
                    env, rec.pos, rec.vel, rec.accel, rec.ncfo_pos, rec.ncfo_step, e, m
                )
                j = int(np.argmin(distances))
                velocities = [h[0][e, j] for h in history]
                if not 0.0 < np.linalg.norm(velocities[-1]) <= env.scenario.v_max:
                    continue  # (another UAV's hit this step, static or fast)
                turned = any(np.linalg.norm(v - velocities[-1]) > 1e-6 for v in velocities[:-1])
                approaches["turned" if turned else "straight"] += 1
                statuses = [STATUSES[h[1][e, m]] if h[1] is not None else "-" for h in history]
                speeds = [round(float(np.linalg.norm(h[2][e, m])), 2) for h in history]
                print(
                    f"batch {b} env {e} uav {m} ncfo {j} at {np.linalg.norm(velocities[-1]):.2f} m/s, "
                    f"turned {turned}; statuses {statuses}; UAV speeds {speeds}",
                    flush=True,
                )

        seeds = list(range(args.seed + 10 * b, args.seed + 10 * b + 10))
        run_batch(
            controller_factory(args.controller), seeds, CBFShield(), on_step,
            num_uavs=args.uavs, patterns=(args.path,), static_ncfos=4, mobile_ncfos=3,
        )  # fmt: skip
    print(dict(approaches))


if __name__ == "__main__":
    main()
