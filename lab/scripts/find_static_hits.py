"""Re-fly one 50-episode batch of a shielded evaluation table and print every step in which a UAV hits a
static NCFO: episode, episode seed, UAV, step, the shield's status for that command, the distances and
speeds of all NCFOs before the step, their in-step distances (the attribution rule's) and the raw state
(JSON lines).  Same controller factory, shield and episode seeds as
``corridor-safe evaluate --shield --seed 0 --batch 50``.

    python lab/scripts/find_static_hits.py --controller default --path cttcttcttc --uavs 36 --start 150
"""

import argparse
import json

import numpy as np

import corridor_safe.runtime.evaluation as evaluation
from corridor_safe.cli import make_controller_factory
from corridor_safe.shields import STATUSES, CBFShield

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("--controller", default="default")
parser.add_argument("--path", default="cttcttcttc")
parser.add_argument("--uavs", type=int, default=36)
parser.add_argument("--episodes", type=int, default=300, help="episodes of the table (seeds depend on it)")
parser.add_argument("--start", type=int, required=True, help="first episode of the batch (a multiple of 50)")
args = parser.parse_args()

seeds = evaluation.episode_seeds(0, args.episodes)[args.start : args.start + 50]
static_so_far = 0


def report_static_hits(env, step: evaluation.StepRecord) -> None:
    global static_so_far
    if step.hits.static == static_so_far:
        return
    static_so_far = step.hits.static
    for e, m in zip(*np.nonzero(step.event == evaluation.COLLIDED_NCFO)):  # every NCFO hit of this step
        print(
            json.dumps(
                {
                    "episode": args.start + int(e),
                    "episode_seed": int(seeds[e]),
                    "uav": int(m),
                    "t": int(env.t[e]),
                    "status": STATUSES[int(step.shielded.status[e, m])],
                    "speed": round(float(np.linalg.norm(step.vel[e, m])), 3),
                    "ncfo_distance_before": np.linalg.norm(step.ncfo_pos[e] - step.pos[e, m], axis=-1)
                    .round(3)
                    .tolist(),
                    "ncfo_speed": np.linalg.norm(step.ncfo_vel[e], axis=-1).round(3).tolist(),
                    "ncfo_in_step_distance": evaluation.ncfo_in_step_distances(
                        env, step.pos, step.vel, step.accel, step.ncfo_pos, step.ncfo_step, e, m
                    )
                    .round(3)
                    .tolist(),
                    "state_before": {
                        "uav_pos": step.pos[e, m].tolist(),
                        "uav_vel": step.vel[e, m].tolist(),
                        "accel": step.accel[e, m].tolist(),
                        "ncfo_pos": step.ncfo_pos[e].tolist(),
                        "ncfo_step": step.ncfo_step[e].tolist(),
                    },
                }
            ),
            flush=True,
        )


_, _, hits = evaluation.run_batch(
    make_controller_factory(args.controller, 0),
    seeds,
    CBFShield(),
    on_step=report_static_hits,
    patterns=(args.path,),
    num_uavs=args.uavs,
    static_ncfos=4,
    mobile_ncfos=3,
    incident_check="in_step",
)
print(json.dumps({"batch_start": args.start, **hits.as_record()}))
