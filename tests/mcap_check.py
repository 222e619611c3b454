#!/usr/bin/env python3
"""Opens a rig recording with the Python `mcap` package (a reader the rig did not
write), lists its channels with their schemas, and checks that every JSON message
parses and that JSON channels carry a JSON Schema. Exits non-zero on any problem.

    python3 tests/mcap_check.py runs/sim/run.mcap
"""
import json
import sys

from mcap.reader import make_reader


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "no summary section: the file was not finished"
        counts = summary.statistics.channel_message_counts
        json_topics = set()
        for cid, ch in sorted(summary.channels.items()):
            schema = summary.schemas.get(ch.schema_id)
            name = schema.name if schema else "-"
            enc = schema.encoding if schema else "-"
            print(f"{ch.topic}\t{ch.message_encoding}\t{name}\t{enc}\t{counts.get(cid, 0)}")
            if ch.message_encoding == "json":
                assert schema is not None and schema.encoding == "jsonschema", f"{ch.topic}: JSON without a JSON Schema"
                doc = json.loads(schema.data)
                assert doc.get("type") == "object", f"{ch.topic}: schema is not an object schema"
                json_topics.add(ch.topic)
        parsed = 0
        last_log_time = 0
        for schema, channel, message in reader.iter_messages():
            last_log_time = max(last_log_time, message.log_time)
            if channel.message_encoding == "json":
                obj = json.loads(message.data)
                assert isinstance(obj, dict), f"{channel.topic}: not a JSON object"
                parsed += 1
        metadata = [m.name for m in reader.iter_metadata()]
    assert parsed > 0, "no JSON message"
    print(f"{len(json_topics)} JSON channels, {parsed} JSON messages parsed, metadata {metadata}")
    print(f"last log_time {last_log_time}")


if __name__ == "__main__":
    main(sys.argv[1])
