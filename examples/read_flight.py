#!/usr/bin/env python3
"""Reads a quadrig flight (flight.mcap) with the official MCAP reader and plots it.

    python3 -m venv .venv
    .venv/bin/pip install --only-binary=:all: mcap mcap-ros2-support matplotlib
    .venv/bin/python examples/read_flight.py runs/<run-dir> [out.png]

The full-rate channels are CDR with ros2msg schemas (decoded by mcap-ros2-support), the
others JSON; chunks are LZ4 or zstd (`--compression`), which the reader decompresses. The
log time of every message is the rig's clock, tick x period, in ns: it is the time axis
here. Without matplotlib it prints a summary instead of a plot.
"""

import json
import sys
from pathlib import Path

from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory


class JsonDecoderFactory(DecoderFactory):
    """Decodes the JSON channels (/events, /tf, /pose, /reference/path)."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def as_dict(m):
    """A decoded message as a dict (ROS 2 messages have their fields as __slots__)."""
    return m if isinstance(m, dict) else {k: getattr(m, k) for k in m.__slots__}


def load(run_dir: Path):
    topics = {}
    with (run_dir / "flight.mcap").open("rb") as f:
        reader = make_reader(
            f, decoder_factories=[Ros2DecoderFactory(), JsonDecoderFactory()]
        )
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            topics.setdefault(channel.topic, []).append(
                (message.log_time, as_dict(decoded))
            )
    return topics


def main() -> None:
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    run_dir = Path(sys.argv[1])
    topics = load(run_dir)
    times = [t * 1e-9 for t, _ in topics.get("/plant/state", [])]
    states = [m for _, m in topics.get("/plant/state", [])]
    refs = [m for _, m in topics.get("/reference", [])]
    events = [m for _, m in topics.get("/events", [])]
    print(f"{run_dir / 'flight.mcap'}:")
    for name, msgs in sorted(topics.items()):
        print(f"  {name:<20} {len(msgs):>8} messages")
    if states:
        last, ref = states[-1], refs[-1]
        err = [last["pos"][i] - ref["pos"][i] for i in range(3)]
        print(f"  {len(states)} cycles, t = {times[0]} .. {times[-1]} s")
        print(f"  final position {last['pos']}, error {err}")
    for e in events[:20]:
        state = "enter" if e["active"] else "leave"
        print(f"  event tick {e['tick']}: {e['process']} {e['kind']} {state} {e['detail']}")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("(matplotlib not installed: summary only)")
        return
    t = times
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for i, name in enumerate(["x", "y", "z"]):
        axes[i].plot(t, [s["pos"][i] for s in states], label=name)
        axes[i].plot(t, [r["pos"][i] for r in refs], "--", label=f"{name} ref")
        axes[i].set_ylabel(f"{name} (m)")
        axes[i].legend(loc="upper right")
    axes[3].plot(t, [s["euler"][2] for s in states], label="psi")
    axes[3].plot(t, [r["euler"][2] for r in refs], "--", label="psi ref")
    axes[3].set_ylabel("psi (rad)")
    axes[3].set_xlabel("t (s)")
    axes[3].legend(loc="upper right")
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else run_dir / "read_flight.png"
    fig.tight_layout()
    fig.savefig(out)
    print(f"plot: {out}")


if __name__ == "__main__":
    main()
