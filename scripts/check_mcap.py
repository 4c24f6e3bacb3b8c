#!/usr/bin/env python3
"""Read a `--mcap` recording with the independent Python `mcap` package (Foxglove's own
reader) and check what Foxglove needs from it: every channel with its schema, JSON messages
that parse, the fields its panels read, and message counts that fit the run.

    python3 scripts/check_mcap.py FILE --robot hexapod|snake --ticks N [--frames]

Exits non-zero with a message naming what is wrong. CI runs it on a `ganglion sim` recording
of each robot (.ci/run).
"""

import argparse
import json
import sys

from mcap.reader import make_reader

CHANNELS = {
    "/can/frames": "ganglion.CanFrame",
    "/tf": "foxglove.FrameTransforms",
    "/world/scene": "foxglove.SceneUpdate",
    "/robot/scene": "foxglove.SceneUpdate",
    "/robot/state": "ganglion.RobotState",
    "/log": "foxglove.Log",
}


def fail(msg):
    sys.exit(f"check_mcap: {msg}")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("file")
    p.add_argument("--robot", choices=["hexapod", "snake"], required=True)
    p.add_argument("--ticks", type=int, required=True, help="control ticks of the run")
    p.add_argument("--frames", action="store_true", help="the run was on --bus mem")
    a = p.parse_args()

    with open(a.file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            fail("no summary section (the file was not finished)")
        chans = {c.topic: c for c in summary.channels.values()}
        for topic, name in CHANNELS.items():
            c = chans.get(topic)
            if c is None:
                fail(f"no channel {topic}")
            s = summary.schemas.get(c.schema_id)
            if s is None or s.name != name or s.encoding != "jsonschema":
                fail(f"{topic}: schema {s and s.name!r} ({s and s.encoding}), expected {name} (jsonschema)")
            if c.message_encoding != "json":
                fail(f"{topic}: message encoding {c.message_encoding!r}")
            json.loads(s.data)  # the schema itself is JSON
        counts = {t: 0 for t in CHANNELS}
        last = {}
        prev_time = {}
        for schema, channel, message in reader.iter_messages():
            t = channel.topic
            counts[t] += 1
            body = json.loads(message.data)
            if t in prev_time and message.log_time < prev_time[t]:
                fail(f"{t}: log times go back")
            prev_time[t] = message.log_time
            last[t] = body
    n = a.ticks
    want = {"/tf": n, "/robot/scene": n, "/robot/state": n, "/world/scene": 1, "/log": 1}
    for t, k in want.items():
        if counts[t] != k:
            fail(f"{t}: {counts[t]} messages, expected {k}")
    if a.frames and counts["/can/frames"] < n:
        fail(f"/can/frames: {counts['/can/frames']} frames for {n} ticks")
    tf = last["/tf"]["transforms"][0]
    if (tf["parent_frame_id"], tf["child_frame_id"]) != ("world", "base"):
        fail(f"/tf: {tf['parent_frame_id']} -> {tf['child_frame_id']}")
    ent = last["/robot/scene"]["entities"][0]
    world = last["/world/scene"]["entities"][0]
    state = last["/robot/state"]
    if a.robot == "hexapod":
        if len(ent["cubes"]) != 1 or len(ent["lines"]) < 4 or len(ent["spheres"]) < 4:
            fail(f"/robot/scene: hexapod entity {len(ent['cubes'])} cubes, {len(ent['lines'])} legs, {len(ent['spheres'])} feet")
        if len(state["joints"]) != 18 or len(state["contacts"]) < 4:
            fail(f"/robot/state: {len(state['joints'])} joints, {len(state['contacts'])} contacts")
        if not (world["cubes"] or world["triangles"]):
            fail("/world/scene: no ground")
    else:
        if len(ent["spheres"]) != 16 or len(ent["lines"]) != 1:
            fail(f"/robot/scene: snake entity {len(ent['spheres'])} modules")
        if len(state["joints"]) != 8:
            fail(f"/robot/state: {len(state['joints'])} joints")
        if not world["cylinders"]:
            fail("/world/scene: no pegs")
    if a.frames:
        fr = last["/can/frames"]
        if not (0 <= fr["id"] < 1 << 29) or not all(0 <= b <= 255 for b in fr["data"]):
            fail(f"/can/frames: bad frame {fr}")
    print(f"check_mcap: {a.file}: " + ", ".join(f"{t} {c}" for t, c in counts.items()))


if __name__ == "__main__":
    main()
