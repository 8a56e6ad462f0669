"""Reads sandcell recordings with Python's mcap package (an independent reader): prints per file
one JSON line of its messages per channel, and writes every message of a foxglove.* JSON schema
to OUT as a JSON line {"schema": NAME, "message": ...} for a JSON-schema validator.

python3 read.py OUT.jsonl FILE.mcap...
"""
import collections
import json
import sys

from mcap.reader import make_reader

out = open(sys.argv[1], "w")
for path in sys.argv[2:]:
    counts = collections.Counter()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] += 1
            if schema is not None and schema.name.startswith("foxglove.") and channel.message_encoding == "json":
                out.write(json.dumps({"schema": schema.name, "message": json.loads(message.data)}) + "\n")
    print(json.dumps({"file": path, "channels": counts}))
out.close()
