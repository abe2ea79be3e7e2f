#!/usr/bin/env python3
"""Checks a teleop MCAP recording with an independent reader (PyPI `mcap`).

    check_mcap.py FILE [--expect-operator] [--expect-robot]

Asserts that every channel is JSON with a JSON Schema (`json` /
`jsonschema`) whose schema parses, that every message parses and carries a
numeric `t_s`, that log times and `t_s` never decrease within a channel,
that the expected channels exist with their schema names and messages, and
that their rates are plausible for the default profile (commands at the GPP
rate, feedback at the feedback rate, ...; `--gpp-hz` etc. change them).
Prints a summary; exits 1 listing every failed check.
"""

import argparse
import json
import sys
from collections import defaultdict

from mcap.reader import make_reader

ROBOT = {
    "/robot/command": "teleop.Command",
    "/robot/feedback": "teleop.Feedback",
    "/robot/dap": "teleop.DapCycle",
    "/robot/pose": "foxglove.PoseInFrame",
    "/robot/tf": "foxglove.FrameTransform",
    "/robot/sonar": "foxglove.LaserScan",
    "/robot/link": "teleop.RobotLink",
}
OPERATOR = {
    "/operator/command": "teleop.Command",
    "/operator/feedback": "teleop.Feedback",
    "/operator/pose": "foxglove.PoseInFrame",
    "/operator/stick": "teleop.Stick",
    "/operator/torque": "teleop.Torque",
    "/operator/link": "teleop.OperatorLink",
}
# Only with a simulated backend (its true pose, its camera, its world):
# required with --expect-sim, checked when present otherwise.
SIM_ROBOT = {
    "/robot/truth": "foxglove.PoseInFrame",
    "/robot/camera": "foxglove.CompressedImage",
    "/robot/scene": "teleop.Scene",
}
SIM_OPERATOR = {
    "/operator/camera": "foxglove.CompressedImage",
    "/operator/scene": "teleop.Scene",
}
OPTIONAL = {**SIM_ROBOT, **SIM_OPERATOR}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file")
    p.add_argument("--expect-robot", action="store_true", help="require the robot's topics")
    p.add_argument("--expect-operator", action="store_true", help="require the operator's topics")
    p.add_argument("--expect-sim", action="store_true", help="require the simulator's truth, camera and scene")
    p.add_argument("--camera-hz", type=float, default=5.0, help="camera rate (default: 5)")
    p.add_argument("--gpp-hz", type=float, default=20.0, help="command rate (default profile: 20)")
    p.add_argument("--feedback-hz", type=float, default=50.0, help="feedback rate (default: 50)")
    p.add_argument("--dap-hz", type=float, default=20.0, help="DAP and sonar rate (default profile: 20)")
    p.add_argument("--factor", type=float, default=2.0, help="how far a rate may be from the expected one")
    args = p.parse_args()

    failures = []
    channels = {}  # topic -> (schema name, schema encoding, message encoding)
    count = defaultdict(int)
    size = defaultdict(int)
    first = {}
    last = {}
    last_t = {}
    # Feedback log times by robot_time_us, each side: both sides on one clock?
    feedback_at = {"/robot/feedback": {}, "/operator/feedback": {}}
    with open(args.file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            failures.append("no summary: the recording was not finished")
        else:
            for ch in summary.channels.values():
                schema = summary.schemas.get(ch.schema_id)
                channels[ch.topic] = (
                    schema.name if schema else None,
                    schema.encoding if schema else None,
                    ch.message_encoding,
                )
                check_schema(ch.topic, schema, failures)
        for schema, ch, m in reader.iter_messages(log_time_order=False):
            topic = ch.topic
            if topic not in channels:
                channels[topic] = (schema.name if schema else None, schema.encoding if schema else None, ch.message_encoding)
                check_schema(topic, schema, failures)
            count[topic] += 1
            size[topic] += len(m.data)
            if topic in last and m.log_time < last[topic]:
                failures.append(f"{topic}: log time goes back at message {count[topic]}")
            first.setdefault(topic, m.log_time)
            last[topic] = m.log_time
            try:
                value = json.loads(m.data)
            except ValueError as e:
                failures.append(f"{topic}: message {count[topic]} is not JSON: {e}")
                continue
            t = value.get("t_s") if isinstance(value, dict) else None
            if not isinstance(t, (int, float)):
                failures.append(f"{topic}: message {count[topic]} has no numeric t_s")
                continue
            if topic in feedback_at and isinstance(value.get("robot_time_us"), int):
                feedback_at[topic].setdefault(value["robot_time_us"], m.log_time)
            # (/robot/command's t_s is the arrival: in order with one session.)
            if topic in last_t and t < last_t[topic]:
                failures.append(f"{topic}: t_s goes back from {last_t[topic]} to {t}")
            last_t[topic] = t
            stamp = value.get("timestamp")
            if stamp is not None and not (isinstance(stamp.get("sec"), int) and isinstance(stamp.get("nsec"), int)):
                failures.append(f"{topic}: timestamp is not {{sec, nsec}} integers")

    for topic, (_, schema_encoding, message_encoding) in sorted(channels.items()):
        if message_encoding != "json" or schema_encoding != "jsonschema":
            failures.append(f"{topic}: encodings {message_encoding}/{schema_encoding}, not json/jsonschema")
    expected = {}
    if args.expect_robot:
        expected.update(ROBOT)
    if args.expect_operator:
        expected.update(OPERATOR)
    if args.expect_sim:
        expected.update({t: n for t, n in SIM_ROBOT.items() if args.expect_robot})
        expected.update({t: n for t, n in SIM_OPERATOR.items() if args.expect_operator})
    for topic, name in sorted({**expected, **OPTIONAL}.items()):
        if topic not in channels:
            if topic in expected:
                failures.append(f"{topic}: missing")
            continue
        if channels[topic][0] != name:
            failures.append(f"{topic}: schema {channels[topic][0]}, expected {name}")
        if topic in expected and count[topic] == 0:
            failures.append(f"{topic}: no messages")

    def rate(topic):
        span = (last.get(topic, 0) - first.get(topic, 0)) * 1e-9
        return (count[topic] - 1) / span if count[topic] > 1 and span > 0 else None

    rates = {
        "/robot/command": args.gpp_hz,
        "/robot/feedback": args.feedback_hz,
        "/robot/pose": args.feedback_hz,
        "/robot/dap": args.dap_hz,
        "/robot/sonar": args.dap_hz,
        "/robot/link": 10.0,
        "/operator/command": args.gpp_hz,
        "/operator/stick": args.gpp_hz,
        "/operator/torque": args.gpp_hz,
        "/operator/feedback": args.feedback_hz,
        "/operator/link": 10.0,
        "/robot/camera": args.camera_hz,
        "/operator/camera": args.camera_hz,
        "/robot/scene": 1.0,
    }
    for topic, hz in rates.items():
        r = rate(topic)
        if topic in expected and r is not None and not hz / args.factor <= r <= hz * args.factor:
            failures.append(f"{topic}: {r:.1f} Hz, expected about {hz:g} Hz")
    # Over loopback nothing is lost: each side saw what the other sent.
    for sent, seen in [("/operator/command", "/robot/command"), ("/robot/feedback", "/operator/feedback")]:
        if sent in expected and seen in expected and count[sent] and count[seen] < 0.7 * count[sent]:
            failures.append(f"{seen}: {count[seen]} messages for {count[sent]} on {sent}")

    # One file, one clock: a feedback is logged by the operator after the
    # robot logged it, and within a loopback trip. Each side maps its own
    # session clock onto the file's when it starts, which may be off by a
    # preemption between two clock reads: 2 ms of slack before. (Two clocks
    # would be off by the seconds between the sides' starts, or more.)
    both = feedback_at["/robot/feedback"].keys() & feedback_at["/operator/feedback"].keys()
    if "/robot/feedback" in expected and "/operator/feedback" in expected:
        if not both:
            failures.append("no feedback appears on both sides (by robot_time_us)")
        for stamp in sorted(both):
            lag = (feedback_at["/operator/feedback"][stamp] - feedback_at["/robot/feedback"][stamp]) * 1e-9
            if not -0.002 <= lag < 0.1:
                failures.append(f"feedback {stamp} µs: logged by the operator {lag * 1e3:.1f} ms after the robot")
                break

    starts = [first[t] for t in first]
    duration = (max(last.values()) - min(starts)) * 1e-9 if starts else 0.0
    total = sum(size.values())
    print(f"{args.file}: {sum(count.values())} messages on {len(channels)} channels over {duration:.1f} s, "
          f"{total / 1e3:.0f} kB of JSON")
    print(f"  {'topic':<20} {'schema':<26} {'messages':>8} {'Hz':>6} {'B/msg':>6}")
    for topic in sorted(channels):
        r = rate(topic)
        per = size[topic] // count[topic] if count[topic] else 0
        print(f"  {topic:<20} {str(channels[topic][0]):<26} {count[topic]:>8} "
              f"{(f'{r:.1f}' if r else '-'):>6} {per:>6}")
    if failures:
        print(f"FAILED: {len(failures)} checks", file=sys.stderr)
        for f in failures:
            print(f"  {f}", file=sys.stderr)
        return 1
    print("mcap check: all passed")
    return 0


def check_schema(topic, schema, failures):
    if schema is None:
        failures.append(f"{topic}: no schema")
        return
    if not (schema.name.startswith("foxglove.") or schema.name.startswith("teleop.")):
        failures.append(f"{topic}: schema name {schema.name} is neither foxglove.* nor teleop.*")
    try:
        value = json.loads(schema.data)
    except ValueError as e:
        failures.append(f"{topic}: schema {schema.name} is not JSON: {e}")
        return
    if value.get("type") != "object" or "properties" not in value:
        failures.append(f"{topic}: schema {schema.name} is not an object schema")


if __name__ == "__main__":
    sys.exit(main())
