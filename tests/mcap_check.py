#!/usr/bin/env python3
"""Independent check of a softgrasp session.mcap with the PyPI `mcap` package (not our Rust reader).

Usage: mcap_check.py FILE [--allow-truncated]

Prints one JSON report on stdout:
  {"finished": bool, "truncated": bool, "error": str|null,
   "channels": {topic: {"schema": name, "schema_encoding": .., "message_encoding": .., "count": n}},
   "statistics": {topic: n} | null, "metadata": {name: {k: v}}, "first_ns": n, "last_ns": n,
   "problems": [str]}
and exits 1 when a problem was found: a message that does not decode (JSON channels: not JSON; protobuf
channels, the Foxglove ones of issue #21: not decodable with the file's own schema by `mcap-protobuf-support`),
a JSON schema that is not JSON, a channel with encodings other than jsonschema/json or protobuf/protobuf,
statistics that disagree with the messages read, or (without --allow-truncated) a file that is not finished
cleanly. tests/foxglove_check.py checks the protobuf channels further against Foxglove's published schemas.
"""
import json
import sys

try:
    from mcap.reader import make_reader
    from mcap.exceptions import McapError
    from mcap_protobuf.decoder import DecoderFactory
except ImportError:
    print(
        "mcap_check.py: the PyPI `mcap` or `mcap-protobuf-support` package is missing; install them with "
        "`.venv/bin/pip install mcap mcap-protobuf-support` (or scripts/install-deps.sh)",
        file=sys.stderr,
    )
    sys.exit(2)


def stream_messages(path):
    """(schema, channel, message) of every message up to the first damaged record, read front to back
    with the package's StreamReader: the way to read a file whose writer was killed (no summary, and a
    last chunk whose length was never filled in). The damage itself is raised to the caller."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas, channels = {}, {}
    with open(path, "rb") as f:
        for record in StreamReader(f).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise ValueError(f"message on unknown channel {record.channel_id}")
                yield schemas.get(channel.schema_id), channel, record


def main():
    args = sys.argv[1:]
    allow_truncated = "--allow-truncated" in args
    paths = [a for a in args if not a.startswith("--")]
    if len(paths) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    report = {
        "finished": False,
        "truncated": False,
        "error": None,
        "channels": {},
        "statistics": None,
        "metadata": {},
        "first_ns": None,
        "last_ns": None,
        "problems": [],
    }
    problems = report["problems"]
    with open(paths[0], "rb") as f:
        reader = make_reader(f)
        summary = None
        try:
            summary = reader.get_summary()
        except Exception as e:  # a damaged summary: fall back to reading the data section
            report["error"] = f"summary: {e}"
        report["finished"] = summary is not None
        counts = {}
        seen = {}
        protobuf = DecoderFactory()
        decoders = {}
        try:
            messages = (
                reader.iter_messages(log_time_order=False)
                if summary is not None
                else stream_messages(paths[0])
            )
            for schema, channel, message in messages:
                topic = channel.topic
                if topic not in seen:
                    seen[topic] = True
                    entry = {
                        "schema": schema.name if schema else None,
                        "schema_encoding": schema.encoding if schema else None,
                        "message_encoding": channel.message_encoding,
                        "count": 0,
                    }
                    report["channels"][topic] = entry
                    if schema is not None and schema.encoding == "protobuf":
                        if channel.message_encoding != "protobuf":
                            problems.append(f"{topic}: protobuf schema, message encoding {channel.message_encoding!r}")
                        try:
                            decoders[topic] = protobuf.decoder_for("protobuf", schema)
                        except Exception as e:  # noqa: BLE001 - a broken descriptor is the problem reported
                            problems.append(f"{topic}: protobuf schema {schema.name} does not load: {e}")
                        if decoders.get(topic) is None:
                            problems.append(f"{topic}: no protobuf decoder for schema {schema.name}")
                    elif schema is None or schema.encoding != "jsonschema":
                        problems.append(f"{topic}: schema encoding is not jsonschema")
                    else:
                        try:
                            s = json.loads(schema.data)
                            if s.get("type") != "object":
                                problems.append(f"{topic}: schema type is {s.get('type')!r}, not object")
                        except ValueError as e:
                            problems.append(f"{topic}: schema is not JSON: {e}")
                    if topic not in decoders and channel.message_encoding != "json":
                        problems.append(f"{topic}: message encoding is {channel.message_encoding!r}")
                report["channels"][topic]["count"] += 1
                counts[topic] = counts.get(topic, 0) + 1
                if topic in decoders:
                    if decoders[topic] is not None:
                        try:
                            decoders[topic](message.data)
                        except Exception as e:  # noqa: BLE001 - any decode failure is the finding
                            problems.append(f"{topic}: message {message.sequence} does not decode: {e}")
                else:
                    try:
                        json.loads(message.data)
                    except ValueError as e:
                        problems.append(f"{topic}: message {message.sequence} is not JSON: {e}")
                t = message.log_time
                if report["first_ns"] is None or t < report["first_ns"]:
                    report["first_ns"] = t
                if report["last_ns"] is None or t > report["last_ns"]:
                    report["last_ns"] = t
        except (McapError, EOFError, ValueError, OSError, Exception) as e:  # noqa: B014 - report any cut
            report["truncated"] = True
            report["error"] = f"{type(e).__name__}: {e}"
        if summary is not None:
            stats = summary.statistics
            if stats is not None:
                by_topic = {}
                for cid, n in stats.channel_message_counts.items():
                    ch = summary.channels.get(cid)
                    by_topic[ch.topic if ch else str(cid)] = n
                report["statistics"] = by_topic
                if by_topic != counts:
                    problems.append(f"statistics {by_topic} disagree with the messages read {counts}")
        try:
            for m in reader.iter_metadata():
                report["metadata"][m.name] = dict(m.metadata)
        except Exception as e:
            report["metadata_error"] = str(e)
    if not report["finished"] and not allow_truncated:
        problems.append("the file has no summary (not finished cleanly)")
    print(json.dumps(report, indent=1, sort_keys=True))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
