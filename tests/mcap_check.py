#!/usr/bin/env python3
"""Opens a rig recording with the Python `mcap` package (a reader the rig did not
write) and checks what Foxglove and replay need of it. Exits non-zero on any problem.

- Every channel's message encoding, and every schema encoding, is one of MCAP's
  well-known ones (no channel Foxglove cannot decode).
- Every `foxglove.*` schema is, field by field, the official one of that name (the
  copies in assets/foxglove-schemas), and every message on those channels validates
  against it; every `rig.*` schema states all its fields as required and every
  message validates against it.
- The exact payloads (the `rig.wire` attachments) decode with python/rig_wire.py, and
  each equals, value for value, its message on the key's JSON channel (or, for one
  holding a NaN or an infinity, on `<key>/nonfinite`, whose floats are text).

Prints one line per channel (topic, message encoding, schema name, schema encoding,
message count), then totals and the last log time.

    python3 tests/mcap_check.py runs/sim/run.mcap
"""
import json
import math
import pathlib
import sys

import jsonschema
from mcap.reader import make_reader

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "python"))
import rig_wire  # noqa: E402

# MCAP's well-known encodings (mcap.dev/spec/registry).
MESSAGE_ENCODINGS = {"ros1", "cdr", "protobuf", "flatbuffer", "cbor", "msgpack", "json"}
SCHEMA_ENCODINGS = {"protobuf", "flatbuffer", "ros1msg", "ros2msg", "ros2idl", "omgidl", "jsonschema"}
OFFICIAL = REPO / "assets" / "foxglove-schemas"


def structure(schema, path="$"):
    """What a schema says field by field: types, required, properties (recursively),
    items, enum constants; descriptions and titles of nested objects left out."""
    out = {"type": schema.get("type"), "required": sorted(schema.get("required", []))}
    if "oneOf" in schema:
        out["oneOf"] = sorted(json.dumps(c.get("const")) for c in schema["oneOf"])
    for bound in ("minimum", "maximum"):
        if bound in schema:
            out[bound] = schema[bound]
    if "properties" in schema:
        out["properties"] = {k: structure(v, f"{path}.{k}") for k, v in schema["properties"].items()}
    if "items" in schema:
        out["items"] = structure(schema["items"], f"{path}[]")
    return out


def same(a, b):
    """Equal values, floats bit for bit (-0.0 is not 0.0)."""
    if isinstance(a, float) or isinstance(b, float):
        a, b = float(a), float(b)
        return (a == b and math.copysign(1, a) == math.copysign(1, b)) or (math.isnan(a) and math.isnan(b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


def varint(data, pos):
    value, shift = 0, 0
    while True:
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if byte & 0x80 == 0:
            return value, pos
        shift += 7


def wire_records(data):
    """The WireRecords of a rig.wire attachment: (key, log ns, publish ns, payload)."""
    pos = 0
    while pos < len(data):
        n, pos = varint(data, pos)
        key = data[pos:pos + n].decode()
        pos += n
        log_ns, pos = varint(data, pos)
        pub_ns, pos = varint(data, pos)
        n, pos = varint(data, pos)
        yield key, log_ns, pub_ns, bytes(data[pos:pos + n])
        pos += n


def identity(topic, obj):
    h = obj["header"]
    topic = topic.removesuffix("/nonfinite")
    return (topic, h["seq"], h["sender"]["role"], h["sender"]["instance"], h["stamp_ns"])


def main(path):
    problems = []
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "no summary section: the file was not finished"
        counts = summary.statistics.channel_message_counts
        validators = {}
        for cid, ch in sorted(summary.channels.items()):
            schema = summary.schemas.get(ch.schema_id)
            name = schema.name if schema else "-"
            enc = schema.encoding if schema else "-"
            print(f"{ch.topic}\t{ch.message_encoding}\t{name}\t{enc}\t{counts.get(cid, 0)}")
            if ch.message_encoding not in MESSAGE_ENCODINGS:
                problems.append(f"{ch.topic}: message encoding {ch.message_encoding!r} is not well known")
            if schema is None or schema.encoding not in SCHEMA_ENCODINGS:
                problems.append(f"{ch.topic}: schema encoding {enc!r} is not well known")
                continue
            doc = json.loads(schema.data)
            if name.startswith("foxglove."):
                official = OFFICIAL / f"{name.split('.', 1)[1]}.json"
                if not official.is_file():
                    problems.append(f"{ch.topic}: no official copy of {name}")
                    continue
                if structure(doc) != structure(json.loads(official.read_text())):
                    problems.append(f"{ch.topic}: {name} differs from {official.name} field by field")
            elif name.startswith("rig."):
                if doc.get("type") != "object":
                    problems.append(f"{ch.topic}: schema is not an object schema")

                def all_required(s, where):
                    if "properties" in s and sorted(s.get("required", [])) != sorted(s["properties"]):
                        problems.append(f"{ch.topic}: {name}{where} does not require all of its fields")
                    for k, v in s.get("properties", {}).items():
                        all_required(v, f"{where}.{k}")

                all_required(doc, "")
            validators[cid] = jsonschema.Draft7Validator(doc)
        json_by_identity = {}
        parsed = 0
        last_log_time = 0
        invalid = 0
        for schema, channel, message in reader.iter_messages():
            last_log_time = max(last_log_time, message.log_time)
            obj = json.loads(message.data)
            parsed += 1
            errors = list(validators[channel.id].iter_errors(obj)) if channel.id in validators else []
            if errors:
                invalid += 1
                if invalid <= 5:
                    problems.append(f"{channel.topic}: message {message.sequence} invalid: {errors[0].message}")
            if schema.name.startswith("rig.") and schema.name != "rig.Undecodable":
                json_by_identity[identity(channel.topic, obj)] = obj
        metadata = [m.name for m in reader.iter_metadata()]
        attachments = wire = matched = 0
        for a in reader.iter_attachments():
            if a.name != "rig.wire":
                continue
            attachments += 1
            for key, _, _, payload in wire_records(a.data):
                wire += 1
                name = rig_wire.message_of_key(key)
                if name is None:
                    continue
                try:
                    value = rig_wire.decode(name, payload)
                except rig_wire.WireError:
                    continue  # kept as <key>/undecodable
                obj = json_by_identity.get(identity(key, value))
                if obj is None or not same(obj, value):
                    problems.append(f"{key}: wire bytes of seq {value['header']['seq']} differ from its JSON message")
                else:
                    matched += 1
    if parsed == 0:
        problems.append("no message")
    if wire == 0 or matched == 0:
        problems.append(f"{attachments} rig.wire attachments with {wire} records, {matched} matching their JSON")
    print(f"{len(summary.channels)} channels, {parsed} JSON messages parsed, metadata {metadata}")
    print(f"{attachments} rig.wire attachments, {wire} wire records, {matched} equal to their JSON message")
    print(f"last log_time {last_log_time}")
    for p in problems[:30]:
        print(f"problem: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
