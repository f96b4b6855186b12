#!/usr/bin/env python3
"""Checks a quadrig flight recording with the official MCAP reader (PyPI `mcap`).

Usage: check_flight.py RUN_DIR [RUN_DIR ...]

For each run directory: reads every message of flight.mcap (its LZ4 or zstd chunks
decompressed by the reader, which names the compressions it met) and decodes it against the schema embedded in the file: CDR messages with the
official ROS 2 decoder (PyPI `mcap-ros2-support`) from their `ros2msg` schema, whose
layout must also account for every byte of the message; JSON messages validated against
their JSON Schema (PyPI `jsonschema`). Checks the message count against the summary's
statistics and the log times (tick x period, in ns), then recomputes IAE of x, y, z and
psi from the decoded /plant/state and /reference messages and compares them with
metrics.json for exact equality: the same operations in the same order as
shared/src/metrics.rs (trapezoid rule, accumulated left to right, psi error wrapped as in
shared/src/control/mod.rs), on the same f64 values, so the sums are bit-identical.
Exits 1 on the first failure, printing what differed.
"""

import json
import math
import sys
from pathlib import Path

import jsonschema
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

PRIMITIVE_SIZE = {
    "bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
    "int32": 4, "uint32": 4, "float32": 4, "int64": 8, "uint64": 8, "float64": 8,
}


def ros2msg_layout(path, name: str, text: str):
    """(field names, CDR size in bytes) of a ros2msg schema of fixed-size primitives."""
    names, offset = [], 0
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        typ, field = line.split()[:2]
        count = 1
        if typ.endswith("]"):
            typ, n = typ[:-1].split("[")
            count = int(n)
        size = PRIMITIVE_SIZE.get(typ)
        if size is None:
            raise SystemExit(f"{path}: {name}: field {field} of type {typ} unexpected")
        offset = (offset + size - 1) // size * size + size * count
        names.append(field)
    return names, 4 + offset


def wrap_angle(a: float) -> float:
    tau = math.tau
    w = a - tau * math.floor((a + math.pi) / tau)
    return w + tau if w <= -math.pi else w


def check(run_dir: Path) -> None:
    path = run_dir / "flight.mcap"
    metrics = json.loads((run_dir / "metrics.json").read_text())
    validators = {}
    layouts = {}
    ros2 = DecoderFactory()
    states, refs = [], []
    counts = {}
    period_ns = None
    with path.open("rb") as f:
        reader = make_reader(f)
        for md in reader.iter_metadata():
            if md.name == "quadrig":
                h = float(md.metadata["period_s"])
                period_ns = round(1e9 / float(md.metadata["rate_hz"]))
        if period_ns is None:
            raise SystemExit(f"{path}: no quadrig metadata record")
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is None:
                raise SystemExit(f"{path}: {channel.topic} has no schema")
            if channel.message_encoding == "cdr":
                if schema.encoding != "ros2msg":
                    raise SystemExit(f"{path}: {channel.topic}: CDR without a ros2msg schema")
                layout = layouts.get(schema.id)
                if layout is None:
                    layout = layouts[schema.id] = ros2msg_layout(
                        path, schema.name, schema.data.decode()
                    )
                names, size = layout
                if len(message.data) != size:
                    raise SystemExit(
                        f"{path}: {channel.topic} seq {message.sequence}: "
                        f"{len(message.data)} bytes, {schema.name} has {size}"
                    )
                decoded = ros2.decoder_for("cdr", schema)(message.data)
                msg = {n: getattr(decoded, n) for n in names}
            elif channel.message_encoding == "json":
                if schema.encoding != "jsonschema":
                    raise SystemExit(f"{path}: {channel.topic}: JSON without a JSON Schema")
                v = validators.get(schema.id)
                if v is None:
                    doc = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(doc)
                    v = validators[schema.id] = jsonschema.Draft202012Validator(doc)
                msg = json.loads(message.data)
                errors = list(v.iter_errors(msg))
                if errors:
                    raise SystemExit(
                        f"{path}: {channel.topic} seq {message.sequence} fails "
                        f"{schema.name}: {errors[0].message}"
                    )
            else:
                raise SystemExit(
                    f"{path}: {channel.topic}: encoding {channel.message_encoding!r}"
                )
            if "tick" in msg and message.log_time != msg["tick"] * period_ns:
                raise SystemExit(
                    f"{path}: {channel.topic} tick {msg['tick']} logged at "
                    f"{message.log_time} ns, not tick x {period_ns} ns"
                )
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/plant/state":
                states.append(msg)
            elif channel.topic == "/reference":
                refs.append(msg)
    if len(states) != metrics["cycles"] or len(refs) != len(states):
        raise SystemExit(
            f"{path}: {len(states)} states, {len(refs)} references, "
            f"metrics.json says {metrics['cycles']} cycles"
        )
    states.sort(key=lambda m: m["tick"])
    refs.sort(key=lambda m: m["tick"])
    iae = [0.0, 0.0, 0.0, 0.0]
    prev = [0.0, 0.0, 0.0, 0.0]
    for n, (s, r) in enumerate(zip(states, refs)):
        assert s["tick"] == r["tick"]
        e = [
            s["pos"][0] - r["pos"][0],
            s["pos"][1] - r["pos"][1],
            s["pos"][2] - r["pos"][2],
            wrap_angle(s["euler"][2] - r["euler"][2]),
        ]
        for i in range(4):
            a = abs(e[i])
            if n > 0:
                iae[i] += 0.5 * h * (a + prev[i])
            prev[i] = a
    for i, ch in enumerate(["x", "y", "z", "psi"]):
        want = metrics["channels"][ch]["iae"]
        if iae[i] != want:
            raise SystemExit(
                f"{path}: IAE {ch} recomputed {iae[i]!r}, metrics.json {want!r}"
            )
    total = sum(counts.values())
    if summary is None or summary.statistics is None:
        raise SystemExit(f"{path}: no summary statistics")
    if total != summary.statistics.message_count:
        raise SystemExit(
            f"{path}: read {total} messages, the statistics say "
            f"{summary.statistics.message_count}"
        )
    with path.open("rb") as f:
        records = StreamReader(f, emit_chunks=True, validate_crcs=True).records
        codecs = sorted({r.compression for r in records if isinstance(r, Chunk)})
    print(
        f"{path}: {total} messages on {len(counts)} topics ({', '.join(codecs)} chunks), "
        f"decoded against their embedded schemas; IAE x, y, z, psi equal metrics.json exactly"
    )


def main() -> None:
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    for d in sys.argv[1:]:
        check(Path(d))


if __name__ == "__main__":
    main()
