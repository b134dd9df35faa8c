#!/usr/bin/env python3
"""Checks crossvs MCAP logs with tools that share no code with crossvs.

Reads each file with the `mcap` package (PyPI) and, for every channel whose schema is a
Foxglove one (`foxglove.*`), checks the encodings (message `json`, schema `jsonschema`),
that the schema is a valid JSON Schema, and validates every message against it
(`jsonschema`, draft 2020-12). CompressedImage data must decode from base64 to an image of
its format (JPEG or PNG signature). Prints a JSON report on stdout:
{"FILE": {"TOPIC": {"schema", "message_encoding", "schema_encoding", "count",
"log_times", "timestamps", "last"}}}, where `timestamps` are the messages' own time stamps
in ns (for ImageAnnotations, the first annotation's) and `last` is the last message (not
for images). Exits 1 with the reason on stderr on the
first failure.

usage: check_log.py LOG.mcap [LOG.mcap ...]
"""
import base64
import json
import sys

import jsonschema
from mcap.reader import make_reader

SIGNATURES = {"jpeg": b"\xff\xd8\xff", "png": b"\x89PNG\r\n\x1a\n"}


def fail(message):
    print(f"check_log.py: {message}", file=sys.stderr)
    sys.exit(1)


def stamp_ns(t):
    return t["sec"] * 1_000_000_000 + t["nsec"]


def message_stamp(schema, msg):
    if "timestamp" in msg:
        return stamp_ns(msg["timestamp"])
    if schema == "foxglove.ImageAnnotations" and msg["points"]:
        return stamp_ns(msg["points"][0]["timestamp"])
    if schema == "foxglove.FrameTransforms" and msg["transforms"]:
        return stamp_ns(msg["transforms"][0]["timestamp"])
    if schema == "foxglove.SceneUpdate" and msg["entities"]:
        return stamp_ns(msg["entities"][0]["timestamp"])
    return None


def check(path):
    topics = {}
    validators = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if schema is None or not schema.name.startswith("foxglove."):
                continue
            topic = channel.topic
            if channel.id not in validators:
                if channel.message_encoding != "json" or schema.encoding != "jsonschema":
                    fail(f"{path} {topic}: encodings {channel.message_encoding}/{schema.encoding}")
                doc = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(doc)
                validators[channel.id] = jsonschema.Draft202012Validator(doc)
                topics[topic] = {
                    "schema": schema.name,
                    "message_encoding": channel.message_encoding,
                    "schema_encoding": schema.encoding,
                    "count": 0,
                    "log_times": [],
                    "timestamps": [],
                }
            entry = topics[topic]
            msg = json.loads(message.data)
            errors = sorted(validators[channel.id].iter_errors(msg), key=str)
            if errors:
                fail(f"{path} {topic} message {entry['count']}: {errors[0].message} "
                     f"at {list(errors[0].absolute_path)}")
            if schema.name == "foxglove.CompressedImage":
                data = base64.b64decode(msg["data"], validate=True)
                if not data.startswith(SIGNATURES[msg["format"]]):
                    fail(f"{path} {topic} message {entry['count']}: not a {msg['format']} image")
            entry["count"] += 1
            entry["log_times"].append(message.log_time)
            entry["timestamps"].append(message_stamp(schema.name, msg))
            if schema.name != "foxglove.CompressedImage":
                entry["last"] = msg
    return topics


def main():
    if len(sys.argv) < 2:
        fail("usage: check_log.py LOG.mcap [LOG.mcap ...]")
    print(json.dumps({path: check(path) for path in sys.argv[1:]}))


if __name__ == "__main__":
    main()
