"""Shield behaviour reference: capture inputs + outputs of CBFShield().filter on one tree, compare on another.

    python lab/reference/shield_reference.py capture OUT.pkl  # from the root of a checkout of 9d1e632
    python lab/reference/shield_reference.py compare OUT.pkl  # in this tree (public CBFShield.filter only)
The pickle (7 MB) is not committed: the capture makes it again.
Cases: the bench-shield view sets (2,000 views each at 0/6/20 sensed objects, seed 0, 36 UAVs cttcttc) and
1,000 seeded random safe states with five kinds of nominal command.
"""

import pickle
import sys

import numpy as np

SETTINGS_OUT = ("status", "accel", "state_safe", "rows")


class RenamedModules(pickle.Unpickler):
    MOVED = {
        m: f"corridor_safe.core.{m}" for m in ("geometry", "scenario", "kinematics", "env", "observation")
    }

    def find_class(self, module, name):
        if module.startswith("corridor_safe.") and module.split(".")[1] in self.MOVED:
            try:
                return super().find_class(self.MOVED[module.split(".")[1]], name)
            except (ImportError, AttributeError):
                pass
        return super().find_class(module, name)


def run(shield, case):
    r = shield.filter(
        case["pos"],
        case["vel"],
        case["a_nom"],
        case["route"],
        case["corridor"],
        case["obj_pos"],
        case["obj_vel"],
        case["coop"],
        case["mobile"],
    )
    return dict(
        status=r.status,
        accel=np.asarray(r.accel, float).copy(),
        state_safe=bool(r.state_safe),
        rows=int(r.rows),
    )


def capture(path):
    sys.path.insert(0, "tests/safety")
    from helpers import random_safe_state
    from test_shield_invariance import NOMINALS, nominal

    from corridor_safe.shields import CBFShield
    from corridor_safe.shields.bench import record_views

    cases = []
    for k in (0, 6, 20):
        for v in record_views(k, 2000, 0):
            cases.append(
                dict(
                    pos=v["pos"],
                    vel=v["vel"],
                    a_nom=v["a_nom"],
                    route=v["route"],
                    corridor=v["corridor"],
                    obj_pos=v["obj_pos"],
                    obj_vel=v["obj_vel"],
                    coop=v["coop"],
                    mobile=v["mobile"],
                    source=f"views{k}",
                )
            )
    shield = CBFShield()
    rng = np.random.default_rng(20261221)
    for i in range(1000):
        st = random_safe_state(shield, rng)
        kind = NOMINALS[i % len(NOMINALS)]
        cases.append(
            dict(
                pos=st["pos"],
                vel=st["vel"],
                a_nom=nominal(kind, st, rng),
                route=st["route"],
                corridor=st["corridor"],
                obj_pos=st["obj_pos"],
                obj_vel=st["obj_vel"],
                coop=st["coop"],
                mobile=np.zeros(len(st["coop"]), bool),
                source=f"random-{kind}",
            )
        )
    shield = CBFShield()
    outputs = [run(shield, c) for c in cases]
    with open(path, "wb") as f:
        pickle.dump(dict(cases=cases, outputs=outputs), f)
    print(f"captured {len(cases)} cases")


def compare(path, tol=1e-9):
    from corridor_safe.shields import CBFShield

    with open(path, "rb") as f:
        data = RenamedModules(f).load()
    shield = CBFShield()
    status_mismatch = rows_mismatch = safe_mismatch = 0
    worst, by_source = 0.0, {}
    for case, ref in zip(data["cases"], data["outputs"]):
        new = run(shield, case)
        d = float(np.abs(new["accel"] - ref["accel"]).max())
        worst = max(worst, d)
        bad = new["status"] != ref["status"] or d > tol
        status_mismatch += new["status"] != ref["status"]
        rows_mismatch += new["rows"] != ref["rows"]
        safe_mismatch += new["state_safe"] != ref["state_safe"]
        s = by_source.setdefault(case["source"], [0, 0])
        s[0] += 1
        s[1] += bad
        if bad and status_mismatch + (d > tol) <= 5:
            print(f"  mismatch {case['source']}: {ref['status']} -> {new['status']}, |da| {d:.3g}")
    print(
        f"{len(data['cases'])} cases: {status_mismatch} status, {rows_mismatch} row-count, {safe_mismatch} "
        f"state_safe mismatches; max |da| {worst:.3g} (tol {tol:g})"
    )
    print("  by source (cases, mismatches):", by_source)
    return 1 if status_mismatch or safe_mismatch or worst > tol else 0


if __name__ == "__main__":
    sys.exit(capture(sys.argv[2]) if sys.argv[1] == "capture" else compare(sys.argv[2]))
