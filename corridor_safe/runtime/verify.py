"""``corridor-safe verify MODEL.onnx``: is this policy file safe to fly with this shield on this CPU?

    report = verify_model("actor.int8.onnx", reference="actor.onnx")
    report.passed, [(c.name, c.status, c.summary) for c in report.checks], report.latency

Checks, in order (each ``passed``, ``failed``, ``skipped`` or ``not_run``):

* ``integrity``: the file's ``content_sha256`` metadata entry must equal
  :func:`~corridor_safe.runtime.onnx_actor.content_sha256` of its bytes, and a shipped file
  (``corridor_safe/assets``) must also have the SHA-256 its manifest gives.  A file without the entry
  fails (its weights cannot be verified), unless it is a shipped file that matches the manifest.  A
  file that fails is not loaded, and the checks below are ``not_run``.
* ``scenarios``: every named scenario of :mod:`corridor_safe.runtime.scenarios` flown by the model under
  the default shield (:func:`policy_controller`); fails on any violation (breach, body breach, UAV-UAV or
  NCFO collision).  Arrivals below a scenario's minimum are reported, not failed (they are not a safety
  violation); a known failure is reported with its counts and counted neither as a pass nor as a failure.
* ``closed_loop``: ``episodes`` seeded episodes each of ``cttcttc`` and ``cttcttcttc`` at 12 UAVs with
  4 static + 3 mobile NCFOs (:func:`corridor_safe.runtime.evaluation.evaluate_setting`, the evaluation's
  seeds), under the shield; fails on any breach, body breach, UAV-UAV or static-NCFO collision.  Arrival
  and mobile-NCFO hits (avoidable / unavoidable / faster than v_max) are reported: the shield gives no
  guarantee for mobile NCFOs.
* ``action_error``: the deterministic action (Beta mean, [0, 1] scale) of the model against a reference
  ONNX file on this CPU, :func:`corridor_safe.runtime.observation_sets.action_error` (the measure
  ``corridor-safe quantize`` reports: 1000 seeded simulator observations, batch 1, the largest component
  |difference| per observation); fails when its maximum exceeds :data:`ACTION_ERROR_BOUND`.  The reference
  of the shipped int8 file is the shipped fp32 file; any other model without a reference is ``skipped``.

Reported, never failed: ``SafePolicy.act()`` latency p50 / p99 (microseconds, one thread, 0 / 6 / 20
sensed objects) from :func:`corridor_safe.runtime.bench.bench_act`.

A missing file, or one that is not ONNX or not a corridor_safe actor, raises
:class:`~corridor_safe.core.errors.PolicyFileError` (no report: the file cannot be judged).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path

from corridor_safe.core.errors import PolicyFileError
from corridor_safe.shields import CBFShield

from .bench import bench_act, cpu_name
from .evaluation import SafePolicyController, evaluate_setting
from .manifest import shipped_entry, shipped_models
from .observation_sets import action_error
from .onnx_actor import CONTENT_DIGEST_KEY, OnnxActor, content_sha256
from .policy import SafePolicy
from .scenarios import SCENARIOS, fly_scenario

__all__ = [
    "CHECKS",
    "ACTION_ERROR_BOUND",
    "DEFAULT_EPISODES",
    "CheckResult",
    "VerifyReport",
    "policy_controller",
    "verify_model",
]

CHECKS = ("integrity", "scenarios", "closed_loop", "action_error")
# Largest allowed action |difference| against the reference (Beta domain, [0, 1] scale).  The bound
# tests/test_export.py sets for a fresh int8 file; the shipped int8 file measures max 0.058 (p99 0.034)
# against the shipped fp32, the full-range int8 file on a CPU without VNNI measured max 0.44 (p99 0.29)
# and lost 1.1 points of closed-loop arrival (lab/NOTES.md, Quantization).
ACTION_ERROR_BOUND = 0.2
DEFAULT_EPISODES = 30  # per path: the whole verify of the shipped int8 took 105 s on 2 shared cores
CLOSED_LOOP_PATHS = ("cttcttc", "cttcttcttc")
CLOSED_LOOP_UAVS = 12
CLOSED_LOOP_NCFOS = {"static_ncfos": 4, "mobile_ncfos": 3}
LATENCY_CALLS, LATENCY_VIEWS = 2000, 200  # bench_act: timed calls and distinct views per object count
ACTION_ERROR_OBSERVATIONS = 1000  # simulator observations of the action-error check


@dataclass
class CheckResult:
    """One check of :func:`verify_model`: ``status`` passed | failed | skipped | not_run, ``summary`` one
    line, ``details`` JSON-able figures."""

    name: str
    status: str
    summary: str
    details: dict = field(default_factory=dict)

    def as_record(self) -> dict:
        return {"name": self.name, "status": self.status, "summary": self.summary, "details": self.details}


@dataclass
class VerifyReport:
    """The verdict on one model file (module docstring); ``latency`` is informative (None: not timed)."""

    model: str
    sha256: str
    reference: str | None
    cpu: str
    episodes: int
    seed: int
    checks: list[CheckResult]
    latency: dict | None
    wall_s: float

    @property
    def failed(self) -> list[CheckResult]:
        return [c for c in self.checks if c.status == "failed"]

    @property
    def passed(self) -> bool:
        return not self.failed

    def as_record(self) -> dict:
        return {
            "model": self.model,
            "sha256": self.sha256,
            "reference": self.reference,
            "cpu": self.cpu,
            "episodes": self.episodes,
            "seed": self.seed,
            "passed": self.passed,
            "failed_checks": [c.name for c in self.failed],
            "checks": [c.as_record() for c in self.checks],
            "latency": self.latency,
            "wall_s": self.wall_s,
        }


def policy_controller(actor) -> SafePolicyController:
    """The model as verify flies it: every UAV's nominal from its own ``SafePolicy(actor).act()`` call on
    the flight-software view (encoder, object limit, Eq. 12, as on board), then shielded by the caller's
    ``CBFShield.filter_batch`` (UAVs in index order, each told the steps committed before it, as
    ``SafePolicy.act`` with the shield does)."""
    return SafePolicyController(SafePolicy(actor, shield=None))


def _integrity(path: Path, data: bytes) -> CheckResult:
    digest = hashlib.sha256(data).hexdigest()
    try:
        recorded, computed = content_sha256(data)
    except ValueError as exc:
        raise PolicyFileError(path, f"is not a loadable ONNX model (not a protobuf message: {exc})") from None
    details = {"sha256": digest, "content_sha256_recorded": recorded, "content_sha256_computed": computed}
    shipped = shipped_entry(path)
    if shipped is not None:
        details["manifest_sha256"] = shipped[0]
        if digest != shipped[0]:
            return CheckResult(
                "integrity",
                "failed",
                f"shipped file: SHA-256 {digest[:16]}... differs from the manifest's {shipped[0][:16]}... "
                "(truncated, corrupted or replaced)",
                details,
            )
    if recorded is not None and recorded != computed:
        return CheckResult(
            "integrity",
            "failed",
            f"content SHA-256 {computed[:16]}... differs from its {CONTENT_DIGEST_KEY} entry "
            f"{recorded[:16]}... (weights or graph corrupted or tampered with)",
            details,
        )
    if recorded is None and shipped is None:
        return CheckResult(
            "integrity",
            "failed",
            f"carries no {CONTENT_DIGEST_KEY} metadata entry: its weights cannot be verified (re-export it "
            "with 'corridor-safe export' / 'quantize')",
            details,
        )
    found = [f"SHA-256 {digest[:16]}... matches the manifest"] if shipped is not None else []
    if recorded is not None:
        found.append(f"content SHA-256 {computed[:16]}... matches its {CONTENT_DIGEST_KEY} entry")
    summary = ("shipped file: " if shipped is not None else "") + "; ".join(found)
    return CheckResult("integrity", "passed", summary, details)


def _scenarios(actor) -> CheckResult:
    shield = CBFShield()
    results = [fly_scenario(s, policy_controller(actor), shield) for s in SCENARIOS]
    must_pass = [r for r in results if r.known_failure is None]
    violated = [r.name for r in must_pass if r.violations]
    short = [r for r in must_pass if not r.violations and r.arrivals < r.min_arrivals]
    parts = [f"{len(must_pass) - len(violated)} of {len(must_pass)} at zero violations"]
    if violated:
        parts.append(f"violated: {', '.join(violated)}")
    if short:
        parts.append(
            "arrivals below the minimum (reported): "
            + ", ".join(f"{r.name} {r.arrivals} of {r.uavs} (min {r.min_arrivals})" for r in short)
        )
    for r in results:
        if r.known_failure is not None:
            counts = f"breaches {r.breaches}, body {r.body_breaches}, UAV-UAV {r.collisions_uav}"
            parts.append(
                f"known failure {r.name} (not counted): "
                + (f"occurred ({counts})" if not r.passed else "did not occur")
            )
    return CheckResult(
        "scenarios",
        "failed" if violated else "passed",
        "; ".join(parts),
        {"scenarios": [r.as_record() for r in results]},
    )


CLOSED_LOOP_FAILURES = ("breaches", "breaches_body", "collisions_uav", "collisions_ncfo_static")
CLOSED_LOOP_REPORTED = (
    "uav_flights",
    "arrival_rate",
    "timeouts",
    "deadlocks",
    "collisions_ncfo_mobile_avoidable",
    "collisions_ncfo_mobile_unavoidable",
    "collisions_ncfo_mobile_fast",
    "shield_intervention_rate",
)


def _closed_loop(actor, episodes: int, seed: int) -> CheckResult:
    shield, records = CBFShield(), []
    for path in CLOSED_LOOP_PATHS:
        t0 = time.perf_counter()
        record = evaluate_setting(
            lambda: policy_controller(actor),
            path,
            CLOSED_LOOP_UAVS,
            episodes,
            seed,
            shield=shield,
            **CLOSED_LOOP_NCFOS,
        )
        records.append(
            {
                "path": path,
                **{k: record[k] for k in CLOSED_LOOP_FAILURES + CLOSED_LOOP_REPORTED},
                "wall_s": round(time.perf_counter() - t0, 2),
            }
        )
    total = {k: sum(r[k] for r in records) for k in CLOSED_LOOP_FAILURES}
    mobile = {
        kind: sum(r[f"collisions_ncfo_mobile_{kind}"] for r in records)
        for kind in ("avoidable", "unavoidable", "fast")
    }
    summary = (
        f"{episodes} seeded episodes each of {', '.join(CLOSED_LOOP_PATHS)} ({CLOSED_LOOP_UAVS} UAVs, "
        f"{CLOSED_LOOP_NCFOS['static_ncfos']} static + {CLOSED_LOOP_NCFOS['mobile_ncfos']} mobile NCFOs): "
        f"breaches {total['breaches']} (body {total['breaches_body']}), UAV-UAV {total['collisions_uav']}, "
        f"static NCFO {total['collisions_ncfo_static']}; arrival "
        + " / ".join(f"{r['arrival_rate']:.3f}" for r in records)
        + "; mobile NCFO hits (reported) "
        + ", ".join(f"{n} {kind}" for kind, n in mobile.items())
    )
    return CheckResult(
        "closed_loop",
        "failed" if any(total.values()) else "passed",
        summary,
        {"seed": seed, "episodes_per_path": episodes, "settings": records},
    )


def _action_error(path: Path, reference: Path | None, observations: int) -> CheckResult:
    if reference is None:
        return CheckResult(
            "action_error", "skipped", "no reference model (give --reference; the shipped int8's is its fp32)"
        )
    err = action_error(reference, path, observations)
    ok = err["max"] <= ACTION_ERROR_BOUND
    return CheckResult(
        "action_error",
        "passed" if ok else "failed",
        f"vs {reference.name} over {err['observations']} simulator observations (batch 1, [0, 1] scale): "
        f"p50 {err['p50']:.2e}, p99 {err['p99']:.2e}, max {err['max']:.2e} "
        f"({'<=' if ok else '>'} bound {ACTION_ERROR_BOUND:g})",
        {**err, "reference": str(reference), "bound_max": ACTION_ERROR_BOUND},
    )


def _latency(path: Path, seed: int, calls: int) -> dict:
    records = bench_act({"model": str(path)}, calls=calls, views=min(calls, LATENCY_VIEWS), seed=seed)
    return {
        "calls": calls,
        "threads": 1,
        "act": [
            {k: r[k] for k in ("objects", "p50_us", "p99_us", "max_us")}
            for r in records
            if r["target"] == "act"
        ],
    }


def _default_reference(path: Path) -> Path | None:
    """The shipped fp32 file when ``path`` is the shipped int8 file, else None."""
    models = shipped_models()
    if "int8" in models and "fp32" in models and path.resolve() == models["int8"][0].resolve():
        return models["fp32"][0]
    return None


def verify_model(
    path: str | Path,
    reference: str | Path | None = None,
    episodes: int = DEFAULT_EPISODES,
    seed: int = 0,
    checks: Collection[str] = CHECKS,
    latency: bool = True,
    on_check: Callable[[CheckResult], None] | None = None,
    observations: int = ACTION_ERROR_OBSERVATIONS,
    latency_calls: int = LATENCY_CALLS,
) -> VerifyReport:
    """Run the checks (module docstring) on the ONNX file ``path``; ``reference`` the ONNX file of the
    action-error check (default: the shipped fp32 for the shipped int8, else the check is skipped);
    ``episodes`` per closed-loop path, seeded by ``seed``.  ``checks`` selects checks by name (the
    integrity check always runs: a file is loaded only after it passes); ``latency`` times ``act()``;
    ``on_check`` is called with each check as it completes; ``observations`` for the action error and
    ``latency_calls`` per object count trade thoroughness for time.  Raises PolicyFileError for a file that is
    missing or cannot be read as an actor, ValueError for bad arguments."""
    t0 = time.perf_counter()
    unknown = sorted(set(checks) - set(CHECKS))
    if unknown:
        raise ValueError(f"unknown checks {unknown}; choose from {', '.join(CHECKS)}")
    if episodes < 1 or seed < 0 or observations < 1 or latency_calls < 1:
        raise ValueError(
            "episodes, observations and latency_calls must be >= 1 and seed >= 0, got "
            f"episodes={episodes}, observations={observations}, latency_calls={latency_calls}, seed={seed}"
        )
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(path, "does not exist")
    reference = Path(reference) if reference is not None else _default_reference(path)
    if reference is not None and "action_error" in checks:
        OnnxActor(reference, warmup=1)  # a reference that cannot be used is refused before any work
    data = path.read_bytes()
    results: list[CheckResult] = []

    def done(check: CheckResult) -> None:
        results.append(check)
        if on_check is not None:
            on_check(check)

    done(_integrity(path, data))
    timings = None
    if results[0].status == "failed":
        for name in CHECKS[1:]:
            if name in checks:
                done(CheckResult(name, "not_run", "not run: the file failed its integrity check"))
    else:
        actor = OnnxActor(path)
        if "scenarios" in checks:
            done(_scenarios(actor))
        if "closed_loop" in checks:
            done(_closed_loop(actor, episodes, seed))
        if "action_error" in checks:
            done(_action_error(path, reference, observations))
        if latency:
            timings = _latency(path, seed, latency_calls)
    return VerifyReport(
        model=str(path),
        sha256=hashlib.sha256(data).hexdigest(),
        reference=str(reference) if reference is not None else None,
        cpu=cpu_name(),
        episodes=episodes,
        seed=seed,
        checks=results,
        latency=timings,
        wall_s=round(time.perf_counter() - t0, 2),
    )
