#!/usr/bin/env python3
"""Independent check of a steadytip MCAP log with the official Python `mcap` package.

Usage: check_mcap.py FILE.mcap

Prints one JSON object to stdout:
  {topic: {"count": n, "unique": u, "seq_min": a, "seq_max": b, "gapless": bool,
           "contiguous": bool, "fields": [...]}}
where seqs are `header.seq` of the decoded JSON messages, `gapless` means every seq in
seq_min..seq_max was seen, `contiguous` that each was seen exactly once (a command repeated by
actuation's safe state breaks it), and `fields` are the sorted top-level keys of the topic's
first message.

A finished file is read with the seeking (summary-based) reader. If that fails (a truncated
file from a killed logger), it is read again from the start with the non-seeking reader, up to
where the file stops being readable; a note about it goes to stderr.

Needs `pip install mcap`.
"""

import json
import sys

from mcap.reader import NonSeekingReader, make_reader


def collect(messages):
    topics = {}
    for _schema, channel, message in messages:
        decoded = json.loads(message.data)
        t = topics.setdefault(channel.topic, {"seqs": [], "fields": sorted(decoded.keys())})
        t["seqs"].append(int(decoded["header"]["seq"]))
    return topics


def read(path):
    with open(path, "rb") as f:
        try:
            return collect(make_reader(f).iter_messages(log_time_order=False)), True
        except Exception as e:  # noqa: BLE001 - any failure means: try the linear way
            print(f"seeking reader failed ({type(e).__name__}: {e}); reading linearly",
                  file=sys.stderr)
    with open(path, "rb") as f:
        collected = []
        try:
            for item in NonSeekingReader(f, validate_crcs=True).iter_messages(
                log_time_order=False
            ):
                collected.append(item)
        except Exception as e:  # noqa: BLE001 - the torn tail of a killed writer
            print(f"linear reader stopped ({type(e).__name__}: {e})", file=sys.stderr)
        return collect(collected), False


def main():
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    topics, _complete = read(sys.argv[1])
    out = {}
    for topic, t in sorted(topics.items()):
        seqs = t["seqs"]
        lo, hi = min(seqs), max(seqs)
        out[topic] = {
            "count": len(seqs),
            "seq_min": lo,
            "seq_max": hi,
            "unique": len(set(seqs)),
            "gapless": len(set(seqs)) == hi - lo + 1,
            "contiguous": len(seqs) == hi - lo + 1 and len(set(seqs)) == len(seqs),
            "fields": t["fields"],
        }
    print(json.dumps(out, sort_keys=True))


if __name__ == "__main__":
    main()
