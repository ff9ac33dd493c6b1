"""Reads every episode of a taco dataset with no taco code, for `taco soak`: the Python `mcap`
package (and mcap-protobuf-support for the Foxglove images) decodes every message of each raw
file and of its derived file when there is one. Prints one JSON object on stdout:
{"episodes": {id: {"raw_messages", "protobuf_decoded", "json_decoded", "derived_steps",
"error"}}}; a file that does not read gets its error and the others are still read.

usage: read_all.py DATASET_DIR RATE_HZ
"""

import glob
import json
import os
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def read_all(path, on_message):
    """Decodes every message of an MCAP file: JSON as JSON, protobuf by its schema."""
    factory = DecoderFactory()
    decoders = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                on_message(channel, "json", json.loads(message.data))
                continue
            if channel.id not in decoders:
                decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            decoder = decoders[channel.id]
            if decoder is None:
                raise ValueError(f"{channel.topic}: no decoder for {channel.message_encoding}")
            on_message(channel, "protobuf", decoder(message.data))
    return summary


def read_raw(path, ep):
    def on_message(channel, kind, _):
        ep["raw_messages"] += 1
        ep[f"{kind}_decoded"] += 1

    summary = read_all(path, on_message)
    ep["summary_messages"] = sum(summary.statistics.channel_message_counts.values())


def read_derived(path, ep):
    def on_message(channel, kind, _):
        if channel.topic == "step":
            ep["derived_steps"] += 1

    read_all(path, on_message)


def main(dataset_dir, rate_hz):
    report = {"episodes": {}}
    for raw_path in sorted(glob.glob(os.path.join(dataset_dir, "raw", "*.mcap"))):
        eid = os.path.basename(raw_path)[: -len(".mcap")]
        ep = {"raw_messages": 0, "summary_messages": None, "protobuf_decoded": 0,
              "json_decoded": 0, "derived_steps": None, "error": None}
        try:
            read_raw(raw_path, ep)
            derived = os.path.join(dataset_dir, "derived", f"{rate_hz}hz", f"{eid}.mcap")
            if os.path.exists(derived):
                ep["derived_steps"] = 0
                read_derived(derived, ep)
        except Exception as e:  # one bad file is reported, not fatal
            ep["error"] = f"{type(e).__name__}: {e}"
        report["episodes"][eid] = ep
    json.dump(report, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
