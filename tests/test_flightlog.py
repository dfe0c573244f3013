"""Flight logs: recorded SafePolicy.act() calls replay bit for bit; a tampered log shows its differences; an
interrupted recording never leaves a file at the target path."""

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap")
from mcap.reader import make_reader  # noqa: E402
from mcap.writer import Writer  # noqa: E402

from corridor_safe.cli import main  # noqa: E402
from corridor_safe.core.controllers import ScriptedController  # noqa: E402
from corridor_safe.core.env import CorridorEnv  # noqa: E402
from corridor_safe.core.errors import ObservationError  # noqa: E402
from corridor_safe.runtime.evaluation import flight_observation  # noqa: E402
from corridor_safe.runtime.flight import FlightObservation  # noqa: E402
from corridor_safe.runtime.flightlog import (  # noqa: E402
    TOPIC_ACT,
    FlightRecorder,
    read_flight_log,
    replay,
)
from corridor_safe.runtime.policy import SafePolicy  # noqa: E402


def views(count: int, seed: int = 3) -> list[FlightObservation]:
    """Flight-software views of the UAVs of a simulated flight (scripted), ``count`` of them."""
    env = CorridorEnv(
        num_envs=1, num_uavs=6, patterns=("cttc",), static_ncfos=2, mobile_ncfos=2, autoreset=True
    )
    env.reset(seed=seed)
    scripted = ScriptedController()
    out: list[FlightObservation] = []
    while len(out) < count:
        out += [flight_observation(env, 0, int(m)) for m in np.flatnonzero(env.flying[0])]
        env.step(scripted(env))
    return out[:count]


def record(path, policy, observations) -> list:
    with FlightRecorder(path, policy):
        return [policy.act(obs) for obs in observations]


def test_recorded_calls_of_the_shipped_policy_replay_with_zero_differences(tmp_path, capsys):
    policy = SafePolicy.default(mode="fail_safe")
    observations = views(40)
    faulty = views(1)[0]
    faulty.velocity = np.array([np.nan, 0.0, 0.0])  # a sensor fault: braking, status fault:velocity
    actions = record(tmp_path / "flight.mcap", policy, observations + [faulty])
    assert capsys.readouterr().out == ""  # flight software gets no stdout
    assert policy.recorder is None  # detached on close
    assert actions[-1].status == "fault:velocity"
    assert not (tmp_path / "flight.mcap.partial").exists()

    log = read_flight_log(tmp_path / "flight.mcap")
    assert log.complete and len(log.calls) == 41
    assert log.policy["actor"]["kind"] == "onnx" and len(log.policy["actor"]["sha256"]) == 64
    assert log.calls[0]["action"]["accel"] == actions[0].accel.tolist()
    report = replay(log)
    assert (report.calls, report.differences) == (41, [])
    assert main(["replay", str(tmp_path / "flight.mcap")]) == 0
    assert "replayed 41 calls: 0 differences" in capsys.readouterr().out


def test_a_strict_policy_that_raises_is_recorded_and_replays_the_same_error(tmp_path):
    policy = SafePolicy.scripted()
    bad = views(1)[0]
    bad.corridor_index = 7  # the route has 4 corridors
    with pytest.raises(ObservationError), FlightRecorder(tmp_path / "f.mcap", policy):
        policy.act(views(1)[0])
        policy.act(bad)
    # Interrupted by the exception: the log of both calls is complete but stays beside the target.
    assert not (tmp_path / "f.mcap").exists()
    log = read_flight_log(tmp_path / "f.mcap.partial")
    assert [c["error"] and c["error"]["type"] for c in log.calls] == [None, "ObservationError"]
    assert replay(log).differences == []


def test_faulty_inputs_are_logged_as_given_and_replay_to_the_same_fault(tmp_path):
    policy = SafePolicy.scripted(mode="fail_safe")
    obs = views(4)
    obs[0].velocity = [0.0, "fast", 0.0]  # not numbers: logged as its repr
    obs[1].objects_cooperative = np.full(len(obs[1].objects_position), 0.5)
    obs[2].route = copy.deepcopy(obs[2].route)
    obs[2].route.corridors[1].radius = float("nan")  # corrupted after construction
    recorder = FlightRecorder(tmp_path / "f.mcap", policy)
    recorder.tag(uav=object())  # not JSON: the call is flown, not logged
    policy.act(obs[3])
    recorder.tag(uav="uav-7")
    statuses = [policy.act(o).status for o in obs[:3]]
    recorder.close()
    assert statuses == ["fault:velocity", "fault:objects_cooperative", "fault:route[1].radius"]
    assert (recorder.calls, recorder.failed_calls) == (3, 1)
    log = read_flight_log(tmp_path / "f.mcap")
    assert [c["action"]["status"] for c in log.calls] == statuses
    assert replay(log).differences == []


SCALAR_TYPES = {"number": (int, float, str), "integer": int, "string": str, "boolean": bool}


def check_declared(schema: dict, value, where: str) -> None:
    """Fail unless ``schema`` keeps to what Foxglove's JSON-schema reader turns into datatypes (one type
    per field: objects with properties, arrays of scalars or objects, scalars) and ``value`` (a message,
    None where a field is null) has the declared type in every declared field ("number" may be a
    non-finite value's string)."""
    kind = schema["type"]
    assert isinstance(kind, str), f"{where}: one type per field, got {kind!r}"
    if value is None:
        return
    if kind == "object":
        assert isinstance(schema["properties"], dict) and isinstance(value, dict), where
        for name, field in schema["properties"].items():
            check_declared(field, value.get(name), f"{where}.{name}")
    elif kind == "array":
        assert schema["items"]["type"] in (*SCALAR_TYPES, "object"), f"{where}: array of arrays"
        for i, item in enumerate(value):
            check_declared(schema["items"], item, f"{where}[{i}]")
    else:
        assert isinstance(value, SCALAR_TYPES[kind]) and (kind == "boolean" or not isinstance(value, bool)), (
            f"{where}: {value!r} is not {kind}"
        )


def test_every_channel_has_a_schema_foxglove_reads_and_the_messages_match_it(tmp_path):
    policy = SafePolicy.default(mode="fail_safe")
    faulty = views(1)[0]
    faulty.velocity = np.array([np.inf, 0.0, 0.0])
    record(tmp_path / "f.mcap", policy, views(5) + [faulty])
    with open(tmp_path / "f.mcap", "rb") as f:
        reader = make_reader(f)
        channels = reader.get_summary().channels.values()
        assert {(c.topic, c.message_encoding) for c in channels} == {
            (topic, "json") for topic in ("/corridor_safe/policy", "/corridor_safe/route", TOPIC_ACT)
        }
        checked = 0
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "jsonschema"
            check_declared(json.loads(schema.data), json.loads(message.data), channel.topic)
            checked += 1
    assert checked == 1 + 1 + 6  # the policy, one route, six calls


def rewrite(source, target, change) -> None:
    """Copy an MCAP file, passing each act message (a dict) through ``change(message)`` first."""
    with open(source, "rb") as f, open(target, "wb") as out:
        reader = make_reader(f)
        writer = Writer(out)
        writer.start()
        summary = reader.get_summary()
        schemas = {
            sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()
        }
        channels = {
            cid: writer.register_channel(c.topic, c.message_encoding, schemas[c.schema_id])
            for cid, c in summary.channels.items()
        }
        for _, channel, message in reader.iter_messages(log_time_order=False):
            data = message.data
            if channel.topic == TOPIC_ACT:
                data = json.dumps(change(json.loads(data))).encode()
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time)
        writer.finish()


def test_a_tampered_log_replays_with_one_line_per_difference_and_a_non_zero_exit(tmp_path, capsys):
    record(tmp_path / "flight.mcap", SafePolicy.scripted(), views(30))

    def tamper(message):
        if message["call"] == 4:  # the recorded command, off by one unit in the last place
            accel = message["action"]["accel"]
            accel[1] = float(np.nextafter(accel[1], np.inf))
        if message["call"] == 9:  # the recorded input: the UAV 1 cm elsewhere
            message["observation"]["position"][0] += 0.01
        return message

    rewrite(tmp_path / "flight.mcap", tmp_path / "tampered.mcap", tamper)
    report = replay(read_flight_log(tmp_path / "tampered.mcap"))
    assert report.calls == 30
    assert {(d.call, d.where) for d in report.differences if d.call == 4} == {(4, "action.accel[1]")}
    assert {d.field for d in report.differences if d.call == 9} >= {"encoded", "action"}
    assert {d.call for d in report.differences} == {4, 9}

    assert main(["replay", str(tmp_path / "tampered.mcap")]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("call 4: action.accel[1]: recorded ")
    assert len(lines) == len(report.differences) + 1
    assert f"{len(report.differences)} differences in 2 calls" in lines[-1]


REPO_ROOT = Path(__file__).resolve().parents[1]
KILLED_RECORDING = """
import os, sys
from corridor_safe.runtime.flightlog import FlightRecorder
from corridor_safe.runtime.policy import SafePolicy
from tests.test_flightlog import views
policy = SafePolicy.scripted()
recorder = FlightRecorder(sys.argv[1], policy, chunk_bytes=1)  # (every message its own chunk)
for obs in views(5):
    policy.act(obs)
os._exit(9)  # killed mid-flight: no close, no clean-up
"""


def test_a_killed_recording_leaves_nothing_at_the_target_path_and_its_written_chunks_readable(tmp_path):
    target = tmp_path / "flight.mcap"
    done = subprocess.run(
        [sys.executable, "-c", KILLED_RECORDING, str(target)], capture_output=True, cwd=REPO_ROOT
    )
    assert done.returncode == 9, done.stderr.decode()
    assert not target.exists()
    log = read_flight_log(tmp_path / "flight.mcap.partial")
    assert (log.complete, len(log.calls)) == (False, 5)
    assert replay(log).differences == []


def test_not_recording_leaves_the_policy_untouched(tmp_path):
    policy = SafePolicy.scripted()
    obs = views(3)
    before = [policy.act(o) for o in obs]
    record(tmp_path / "f.mcap", policy, obs)
    after = [policy.act(o) for o in obs]
    assert policy.recorder is None
    assert [a.accel.tolist() for a in before] == [a.accel.tolist() for a in after]


def test_evaluate_record_writes_a_log_per_setting_that_replays_clean(tmp_path, capsys):
    args = ["evaluate", "--controller", "scripted", "--shield", "--path", "cttc", "--uavs", "4"]
    assert main(args + ["--episodes", "1", "--record", str(tmp_path / "logs")]) == 0
    (log_file,) = (tmp_path / "logs").glob("*.mcap")
    assert log_file.name == "scripted_cttc_4uavs.mcap"
    log = read_flight_log(log_file)
    assert {c["tags"]["uav"] for c in log.calls} == {0, 1, 2, 3}
    assert main(["replay", str(log_file)]) == 0
    assert f"replayed {len(log.calls)} calls: 0 differences" in capsys.readouterr().out


def test_render_draws_a_log_as_a_png(tmp_path):
    pytest.importorskip("matplotlib")
    record(tmp_path / "flight.mcap", SafePolicy.scripted(), views(20))
    out = tmp_path / "flight.png"
    assert main(["render", "--log", str(tmp_path / "flight.mcap"), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
