#!/usr/bin/env python3
"""Checks an etcnet recording with the Python `mcap` reader (PyPI `mcap`), an implementation
that is not etcnet's: the file must open, every channel must carry JSON with a JSON Schema,
every message must parse, and its times and step must agree with the raw frame it carries.

    python3 tests/it/mcap_check.py FILE.mcap

Prints one line per topic and "ok: ..." and exits 0, or prints what is wrong and exits 1 (a
recording without a message is wrong: every run sends frames).
"""

import base64
import json
import struct
import sys

from mcap.reader import make_reader

MAGIC = b"EC"
HEADER = 8


def fail(what):
    print(f"FAIL: {what}")
    sys.exit(1)


def check_frame(topic, seq, msg, frame):
    """The frame's header is consistent and its step is the JSON's `k`."""
    if len(frame) < HEADER or frame[:2] != MAGIC:
        if "rejected" not in msg:
            fail(f"{topic} #{seq}: frame is not a codec frame but is not marked rejected")
        return
    (length,) = struct.unpack_from("<I", frame, 4)
    if length != len(frame) - HEADER and "rejected" not in msg:
        fail(f"{topic} #{seq}: header says {length} payload bytes, frame has {len(frame) - HEADER}")
    if "k" in msg:
        (k,) = struct.unpack_from("<Q", frame, HEADER)
        if k != msg["k"]:
            fail(f"{topic} #{seq}: JSON k = {msg['k']}, frame k = {k}")


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            fail("no summary section")
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        if "etcnet" not in metadata:
            fail(f"no etcnet metadata, only {sorted(metadata)}")
        meta = metadata["etcnet"]
        for key in ("format", "scenario", "clock", "run_id", "command_line"):
            if key not in meta:
                fail(f"the etcnet metadata has no {key}")
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            if channel.message_encoding != "json" or schema is None or schema.encoding != "jsonschema":
                fail(f"{channel.topic}: not JSON with a JSON Schema")
            json.loads(schema.data)
        counts = {}
        last = None
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic
            if last is not None and message.log_time < last:
                fail(f"{topic}: messages are not in log time order")
            last = message.log_time
            msg = json.loads(message.data)
            counts[topic] = counts.get(topic, 0) + 1
            if topic.startswith("/clock/"):
                if message.log_time != msg["at_ns"]:
                    fail(f"{topic}: log_time {message.log_time} is not at_ns {msg['at_ns']}")
                if not isinstance(msg["offset_ns"], int) or not isinstance(msg["rtt_ns"], int) or msg["rtt_ns"] < 0:
                    fail(f"{topic}: a round without an integer offset_ns and round trip rtt_ns: {msg}")
                continue
            if topic.startswith("/shell/"):
                if message.log_time != msg["at_ns"]:
                    fail(f"{topic}: log_time {message.log_time} is not at_ns {msg['at_ns']}")
                continue
            frame = base64.b64decode(msg["frame"])
            check_frame(topic, message.sequence, msg, frame)
            sent, received = msg.get("sent_ns"), msg.get("received_ns")
            want_log = received if received is not None else sent
            if message.log_time != want_log:
                fail(f"{topic} #{message.sequence}: log_time {message.log_time}, received_ns {received}, sent_ns {sent}")
            if sent is not None and message.publish_time != sent:
                fail(f"{topic} #{message.sequence}: publish_time {message.publish_time} is not sent_ns {sent}")
        if not counts:
            fail("no messages: a recording holds at least the frames of its run")
        if summary.statistics is None:
            fail("no statistics record")
        stats = {c.topic: summary.statistics.channel_message_counts.get(i, 0) for i, c in summary.channels.items()}
        for topic in sorted(set(stats) | set(counts)):
            n = counts.get(topic, 0)
            if stats.get(topic) != n:
                fail(f"{topic}: {n} messages read, the statistics say {stats.get(topic)}")
            print(f"{topic}: {n} messages")
        if summary.statistics.message_count != sum(counts.values()):
            fail(f"{sum(counts.values())} messages read, the statistics say {summary.statistics.message_count}")
        print(f"ok: {sum(counts.values())} messages on {len(counts)} topics, run {meta['run_id']}, {meta['clock']}")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__)
        sys.exit(2)
    main(sys.argv[1])
