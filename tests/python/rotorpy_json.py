"""A physics backend for ArduPilot's JSON interface (SIM_JSON) around RotorPy's Multirotor.

It takes the physics' side of the protocol: it binds UDP (127.0.0.1:9002 by default),
receives 40-byte little-endian servo packets (u16 magic 18458, u16 frame_rate Hz,
u32 frame_count, u16 pwm[16] us) and answers each sender with one JSON object per packet,
newline-framed:

    {"timestamp": s, "imu": {"gyro": [FRD rad/s], "accel_body": [FRD m/s^2]},
     "position": [NED m], "velocity": [NED m/s], "quaternion": [w, x, y, z] (FRD to NED)}

PWM channel i (0-based, i < 4) drives RotorPy rotor i + 1: speed = rotor_speed_max *
(pwm - 1000) / 1000, clipped to RotorPy's limits. A new frame_count steps the vehicle by
1 / frame_rate; the same frame_count again gets the same reply without a step; the very
first packet gets the initial state (at rest on the ground at the origin, or at --z0)
without a step.

Test options: --drop-every N ignores every N-th packet received (no step, no reply);
--garbage-every N sends the first half of every N-th reply as a datagram of its own first;
--reset-at S restarts the physics (initial state, time 0) once its time reaches S;
--log FILE writes one JSON line per packet received (its raw bytes and fields as parsed
here); --rotor-directions overrides RotorPy's spin directions. Exits after --seconds of
physics time, or after --idle seconds without a packet (30 s at least before the first).

RotorPy's own ArduPilot class needs a package that is not on PyPI; this file does not use
it. Frames: RotorPy's world is ENU, its body FLU ("GLU"), its quaternion [x, y, z, w]
body to world.
"""

import argparse
import copy
import json
import socket
import struct
import sys
import time

import numpy as np
from rotorpy.vehicles.hummingbird_params import quad_params as hummingbird
from rotorpy.vehicles.multirotor import Multirotor
from scipy.spatial.transform import Rotation as R

MAGIC = 18458
SERVO = struct.Struct("<HHI16H")  # 40 bytes
assert SERVO.size == 40
PWM_MIN, PWM_MAX = 1000.0, 2000.0

# ENU <-> NED (swap x and y, flip z) and FLU <-> FRD (flip y and z).
ENU2NED = R.from_matrix([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
FLU2FRD = R.from_euler("x", np.pi)


def initial_state(z0):
    return {
        "x": np.array([0.0, 0.0, z0]),
        "v": np.zeros(3),
        "q": np.array([0.0, 0.0, 0.0, 1.0]),
        "w": np.zeros(3),
        "wind": np.zeros(3),
        "rotor_speeds": np.zeros(4),
    }


def reply(t, state, accel_enu, g):
    """The JSON text of one state (RotorPy's frames in, ArduPilot's out)."""
    r_flu2enu = R.from_quat(state["q"])
    q = (ENU2NED * r_flu2enu * FLU2FRD).as_quat()  # [x, y, z, w], FRD to NED
    w_frd = FLU2FRD.apply(state["w"])
    f_flu = r_flu2enu.inv().apply(np.asarray(accel_enu) + np.array([0.0, 0.0, g]))
    msg = {
        "timestamp": t,
        "imu": {"gyro": w_frd.tolist(), "accel_body": FLU2FRD.apply(f_flu).tolist()},
        "position": ENU2NED.apply(state["x"]).tolist(),
        "velocity": ENU2NED.apply(state["v"]).tolist(),
        "quaternion": [q[3], q[0], q[1], q[2]],
    }
    return ("\n" + json.dumps(msg) + "\n").encode()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=9002)
    ap.add_argument("--seconds", type=float, default=60.0, help="physics seconds, then exit")
    ap.add_argument("--idle", type=float, default=5.0, help="exit after this long without a packet")
    ap.add_argument("--z0", type=float, default=0.0, help="initial height, m")
    ap.add_argument("--drop-every", type=int, default=0, help="ignore every N-th packet (0: none)")
    ap.add_argument("--garbage-every", type=int, default=0,
                    help="precede every N-th reply with a truncated JSON datagram (0: none)")
    ap.add_argument("--reset-at", type=float, default=None, help="restart the physics once at S s")
    ap.add_argument("--no-aero", action="store_true", help="RotorPy without aerodynamic drag")
    ap.add_argument("--rotor-directions", default=None, help="spin directions, e.g. -1,1,-1,1")
    ap.add_argument("--log", default=None, help="one JSON line per packet received")
    a = ap.parse_args()

    params = copy.deepcopy(hummingbird)
    if a.rotor_directions:
        params["rotor_directions"] = np.array([float(x) for x in a.rotor_directions.split(",")])
    wmax = params["rotor_speed_max"]

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((a.host, a.port))
    sock.settimeout(0.2)
    log = open(a.log, "w") if a.log else None
    print(f"rotorpy_json: listening on {a.host}:{a.port}", file=sys.stderr, flush=True)

    vehicle = None
    dt = None
    state = initial_state(a.z0)
    t = 0.0
    last_frame = None
    last_reply = None
    received = 0
    dropped = 0
    garbage = 0
    replies = 0
    steps = 0
    step_us = []  # RotorPy's own compute per step (its wait for packets left out)
    reset_done = False
    last_packet = time.monotonic()
    while t < a.seconds:
        try:
            data, peer = sock.recvfrom(2048)
        except socket.timeout:
            # Before the first packet, wait longer: the rig may still be starting.
            limit = a.idle if received else max(a.idle, 30.0)
            if time.monotonic() - last_packet > limit:
                break
            continue
        last_packet = time.monotonic()
        if len(data) != SERVO.size:
            continue
        fields = SERVO.unpack(data)
        magic, rate, frame = fields[0], fields[1], fields[2]
        pwm = fields[3:]
        if log:
            log.write(json.dumps({"raw": data.hex(), "magic": magic, "frame_rate": rate,
                                  "frame_count": frame, "pwm": list(pwm)}) + "\n")
            log.flush()
        if magic != MAGIC or rate == 0:
            continue
        received += 1
        if a.drop_every and received % a.drop_every == 0:
            dropped += 1
            continue
        if vehicle is None or dt != 1.0 / rate:
            dt = 1.0 / rate
            vehicle = Multirotor(params, initial_state=state, control_abstraction="cmd_motor_speeds",
                                 aero=not a.no_aero, enable_ground=True,
                                 integrator_kwargs={"method": "RK45", "first_step": dt})
        if last_frame is None or frame < last_frame:
            # First packet (or a new autopilot session): the state as it is.
            last_frame = frame
            last_reply = reply(t, state, np.zeros(3), vehicle.g)
        elif frame > last_frame:
            last_frame = frame
            u = (np.array(pwm[:4], dtype=float) - PWM_MIN) / (PWM_MAX - PWM_MIN)
            omega = np.clip(u, 0.0, 1.0) * wmax
            v0 = state["v"].copy()
            c0 = time.perf_counter()
            state = vehicle.step(state, {"cmd_motor_speeds": omega}, dt)
            step_us.append((time.perf_counter() - c0) * 1e6)
            t += dt
            steps += 1
            accel = (state["v"] - v0) / dt
            if a.reset_at is not None and not reset_done and t >= a.reset_at:
                reset_done = True
                state = initial_state(a.z0)
                t = 0.0
                accel = np.zeros(3)
                print(f"rotorpy_json: physics reset at step {steps}", file=sys.stderr, flush=True)
            last_reply = reply(t, state, accel, vehicle.g)
        replies += 1
        if a.garbage_every and replies % a.garbage_every == 0:
            garbage += 1
            sock.sendto(last_reply[: len(last_reply) // 2], peer)
        sock.sendto(last_reply, peer)
    p50 = float(np.percentile(step_us, 50)) if step_us else 0.0
    print(f"rotorpy_json: {received} packets, {dropped} dropped, {garbage} garbage, "
          f"{steps} steps, t = {t:.3f} s, {p50:.0f} step_us_p50",
          file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
