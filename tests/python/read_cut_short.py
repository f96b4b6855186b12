#!/usr/bin/env python3
"""Reads a quadrig recording cut short (flight.mcap.tmp: its writer killed, no summary,
no footer, perhaps a torn last record) with the official MCAP stream reader (PyPI `mcap`),
message by message, until the bytes end.

Usage: read_cut_short.py FILE

Prints one JSON object: messages per topic, the last /plant/state log time, and how the
file ended ("end of file" for a record torn by the kill, or "whole records" when the last
record was complete). Exits 1 if the reader fails before the end of the bytes.
"""

import json
import sys

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader


def main(path: str) -> int:
    topics, counts, last_state = {}, {}, None
    ended = "whole records"
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True)
        try:
            for r in reader.records:
                if isinstance(r, Channel):
                    topics[r.id] = r.topic
                elif isinstance(r, Message):
                    t = topics.get(r.channel_id, "?")
                    counts[t] = counts.get(t, 0) + 1
                    if t == "/plant/state":
                        last_state = r.log_time
        except EndOfFile:
            ended = "end of file"
    print(json.dumps({"counts": counts, "last_state_ns": last_state, "ended": ended}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
