"""RotorPy's PX4 vehicle (rotorpy.vehicles.px4_multirotor.PX4Multirotor, used unchanged) as
the simulator end of the rig's px4-mavlink bridge.

It listens on TCP --port, waits for the rig's HEARTBEAT (and --first-state-delay seconds
more: a simulator slow to start), then steps the vehicle for --seconds at --rate plus the
rig's start-up exchanges: each step sends HIL_STATE_QUATERNION and HIL_SENSOR and waits up
to 10 ms for HIL_ACTUATOR_CONTROLS (zero speeds if none came). At exit it prints one JSON
line on stdout: steps run, steps that got no command in time, steps that flew a stale
command (one whose time_usec names an older state than the one this step sent: a command
queued behind), both counted by wrapping the connection's recv_match (the vehicle's
behaviour unchanged), and the step cost.
"""

import argparse
import json
import os
import sys
import time

# Speak MAVLink 2 from the first frame, as the rig does.
os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from rotorpy.vehicles.px4_multirotor import PX4Multirotor  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, default=4560)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--vehicle", default="hummingbird", choices=["hummingbird"])
    ap.add_argument("--idle-exit", type=float, default=2.0,
                    help="stop after this many seconds without a command (the rig is gone)")
    ap.add_argument("--first-state-delay", type=float, default=0.0,
                    help="seconds to hold the first state after the rig's HEARTBEAT")
    ap.add_argument("--setup-steps", type=int, default=8,
                    help="the rig's start-up exchanges before its cycle 0 (SETUP_EXCHANGES)")
    ap.add_argument("--no-aero", action="store_true",
                    help="RotorPy without its aerodynamics (frame drag, rotor drag, inflow)")
    a = ap.parse_args()

    from rotorpy.vehicles.hummingbird_params import quad_params

    dt = 1.0 / a.rate
    vehicle = PX4Multirotor(
        quad_params,
        mavlink_url=f"tcpin:localhost:{a.port}",
        lockstep=True,
        aero=not a.no_aero,
        integrator_kwargs={"method": "RK45", "first_step": dt, "max_step": dt},
    )

    if a.first_state_delay > 0:
        time.sleep(a.first_state_delay)

    missed = [0]
    stale = [0]
    waited = [0.0]
    last_cmd = [time.monotonic()]
    recv = vehicle.conn.recv_match

    def counting_recv(*args, **kwargs):
        t0 = time.perf_counter()
        m = recv(*args, **kwargs)
        waited[0] += time.perf_counter() - t0
        if m is None:
            missed[0] += 1
        else:
            last_cmd[0] = time.monotonic()
            # The state this step sent carries int(t * 1e6); the rig's command names the
            # state it answers.
            if m.time_usec < int(vehicle.t * 1e6):
                stale[0] += 1
        return m

    vehicle.conn.recv_match = counting_recv

    state = vehicle.initial_state
    zeros = {"cmd_motor_speeds": np.zeros(quad_params["num_rotors"])}
    # One more state than the rig's cycles: the rig's last step waits for x_N.
    steps = int(round(a.seconds * a.rate)) + 1 + a.setup_steps
    costs = []
    for _ in range(steps):
        t0 = time.perf_counter()
        waited[0] = 0.0
        state = vehicle.step(state, zeros, dt)
        # The vehicle's own cost: the step less its wait for the command.
        costs.append(time.perf_counter() - t0 - waited[0])
        if time.monotonic() - last_cmd[0] > a.idle_exit:
            break
    c = np.array(costs) * 1e6
    print(json.dumps({
        "steps": len(costs),
        "missed_commands": missed[0],
        "stale_commands": stale[0],
        "step_us_p50": float(np.percentile(c, 50)),
        "step_us_p99": float(np.percentile(c, 99)),
        "step_us_mean": float(c.mean()),
        "final_pos": [float(v) for v in state["x"]],
    }), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
