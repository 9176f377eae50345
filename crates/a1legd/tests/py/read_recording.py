"""Reads an a1legd MCAP recording with the `mcap` package from PyPI (the reader other tools
use) and prints what it found as one JSON object, for recorder_mcap.rs to check.

It checks the file the way an independent reader would: the summary and footer exist (the
file was finished), every JSON channel has a JSON schema and every message on it parses as
JSON, carries every property its schema requires and no property the schema lacks; the
protobuf channel (/tf) decodes with the FileDescriptorSet the file carries (`protobuf` from
PyPI) and its transforms are stamped with their log time; log times do not go backwards
within a channel.

Usage: python read_recording.py RECORDING.mcap
"""

import base64
import json
import sys

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from mcap.reader import make_reader
from mcap.exceptions import McapError

JSON_TYPES = {
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "array": lambda v: isinstance(v, list),
    "object": lambda v: isinstance(v, dict),
    "null": lambda v: v is None,
}


def type_ok(schema, value):
    types = schema.get("type")
    if types is None:
        return True
    if isinstance(types, str):
        types = [types]
    if not any(JSON_TYPES[t](value) for t in types):
        return False
    if isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            return False
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            return False
        items = schema.get("items")
        if items and not all(type_ok(items, v) for v in value):
            return False
    if "enum" in schema and value not in schema["enum"]:
        return False
    return True


def protobuf_class(schema):
    """The message class `schema.name` built from the schema's FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def check_transforms(cls, topic, message, problems, frames):
    msg = cls.FromString(message.data)
    for t in msg.transforms:
        stamp = t.timestamp.seconds * 1_000_000_000 + t.timestamp.nanos
        if stamp != message.log_time:
            problems.append(f"{topic} seq {message.sequence}: stamp {stamp} != log time")
        frames.add((t.parent_frame_id, t.child_frame_id))


def main(path):
    problems = []
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            print(json.dumps({"error": "no summary section: the file was not finished"}))
            return 1
        channels = {}
        for cid, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            channels[channel.topic] = {
                "id": cid,
                "message_encoding": channel.message_encoding,
                "schema_name": schema.name if schema else None,
                "schema_encoding": schema.encoding if schema else None,
                "schema": (
                    json.loads(schema.data)
                    if schema and schema.encoding == "jsonschema"
                    else base64.b64encode(schema.data).decode() if schema else None
                ),
            }
        stats = summary.statistics
        counts = {}
        first = {}
        last = {}
        by_tick = {}
        offsets = set()
        last_log_time = {}
        frames = set()
        decoders = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if channel.message_encoding == "protobuf":
                if schema.id not in decoders:
                    decoders[schema.id] = protobuf_class(schema)
                check_transforms(decoders[schema.id], topic, message, problems, frames)
                continue
            try:
                body = json.loads(message.data)
            except ValueError as e:
                problems.append(f"{topic} seq {message.sequence}: not JSON: {e}")
                continue
            js = json.loads(schema.data)
            props = js.get("properties", {})
            for key in js.get("required", []):
                if key not in body:
                    problems.append(f"{topic} seq {message.sequence}: missing {key}")
            for key, value in body.items():
                if key not in props:
                    problems.append(f"{topic} seq {message.sequence}: {key} not in schema")
                elif not type_ok(props[key], value):
                    problems.append(
                        f"{topic} seq {message.sequence}: {key}={value!r} does not match {props[key]}"
                    )
            if message.log_time < last_log_time.get(topic, 0):
                problems.append(f"{topic} seq {message.sequence}: log time went backwards")
            last_log_time[topic] = message.log_time
            if message.publish_time != message.log_time:
                problems.append(f"{topic} seq {message.sequence}: publish_time != log_time")
            if "time_ns" not in body:
                # /robot_description: the URDF, once.
                first.setdefault(topic, {"bytes": len(body.get("data", ""))})
                continue
            offsets.add(message.log_time - body["time_ns"])
            first.setdefault(topic, body)
            last[topic] = body
            if topic != "/events" and body["tick"] in (0, 1, 777):
                by_tick.setdefault(str(body["tick"]), {})[topic] = body
        events = [
            json.loads(m.data)
            for _, _, m in make_reader(open(path, "rb")).iter_messages(topics=["/events"])
        ]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    out = {
        "channels": channels,
        "counts": counts,
        "statistics": {
            "message_count": stats.message_count if stats else None,
            "channel_message_counts": {
                str(k): v for k, v in (stats.channel_message_counts.items() if stats else [])
            },
            "message_start_time": stats.message_start_time if stats else None,
            "message_end_time": stats.message_end_time if stats else None,
        },
        "first": first,
        "last": last,
        "by_tick": by_tick,
        "events": events,
        "log_time_offsets": sorted(offsets),
        "metadata": metadata,
        "frames": sorted(list(f) for f in frames),
        "problems": problems,
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    try:
        sys.exit(main(sys.argv[1]))
    except McapError as e:
        print(json.dumps({"error": f"mcap refused the file: {e}"}))
        sys.exit(1)
