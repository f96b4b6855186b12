#!/usr/bin/env python3
"""Checks a quadrig flight recording with the official MCAP reader (PyPI `mcap`).

Usage: check_flight.py RUN_DIR [RUN_DIR ...]

For each run directory: reads every message of flight.mcap, decodes it as JSON and
validates it against the JSON Schema embedded in the file (PyPI `jsonschema`), checks the
log times (tick x period, in ns), then recomputes IAE of x, y, z and psi from the decoded
/plant/state and /reference messages and compares them with metrics.json for exact
equality: the same operations in the same order as shared/src/metrics.rs (trapezoid
rule, accumulated left to right, psi error wrapped as in shared/src/control/mod.rs), on
the same f64 values, so the sums are bit-identical.
Exits 1 on the first failure, printing what differed.
"""

import json
import math
import sys
from pathlib import Path

import jsonschema
from mcap.reader import make_reader


def wrap_angle(a: float) -> float:
    tau = math.tau
    w = a - tau * math.floor((a + math.pi) / tau)
    return w + tau if w <= -math.pi else w


def check(run_dir: Path) -> None:
    path = run_dir / "flight.mcap"
    metrics = json.loads((run_dir / "metrics.json").read_text())
    validators = {}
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
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is None or schema.encoding != "jsonschema":
                raise SystemExit(f"{path}: {channel.topic} has no JSON Schema")
            if channel.message_encoding != "json":
                raise SystemExit(f"{path}: {channel.topic} is not JSON")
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
    print(
        f"{path}: {total} messages on {len(counts)} topics, all valid against their "
        f"embedded schemas; IAE x, y, z, psi equal metrics.json exactly"
    )


def main() -> None:
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    for d in sys.argv[1:]:
        check(Path(d))


if __name__ == "__main__":
    main()
