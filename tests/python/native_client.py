#!/usr/bin/env python3
"""Reference vehicle for the rig's native protocol (docs/bridges.md, "Native protocol").

Answers HELLO, receives COMMANDs, steps a vehicle one period per new command and sends
a STATE back. The protocol needs only the standard library; the vehicle is RotorPy 3.0's
Multirotor with its hummingbird parameters (imported when the first HELLO comes).

    native_client.py --listen 127.0.0.1:9100 [--drop-every N] [--stop-after S]
"""
import argparse, socket, struct, sys, time, zlib

MAGIC, VERSION = b"QRGN", 1
HELLO, HELLO_ACK, COMMAND, STATE, BYE = 1, 2, 3, 4, 5
HDR = struct.Struct("<4sHHIQQ")          # magic, version, kind, session, seq, timestamp_us
HELLO_P = struct.Struct("<QHHIdd")       # period_ns, motors, flags, reserved, w_min, w_max
ACK_P = struct.Struct("<HHI")            # motors, reserved, provides (mask bits)
CMD_P = struct.Struct("<HHI4d16f")       # flags, motors, period_us, omega[4], fractions[16]
STATE_P = struct.Struct("<QII26d")       # ack, mask, flags, pos, vel, quat, rates, accel, motors, euler, euler_rates
ARMED, INITIAL = 1, 4                    # COMMAND flags (LOCKSTEP = 2 is informational here)
POS, VEL, QUAT, RATES, MOTORS = 1, 2, 4, 8, 32  # STATE mask bits this vehicle fills
ON_GROUND = 1
LENGTHS = {HELLO: HELLO_P.size, HELLO_ACK: ACK_P.size, COMMAND: CMD_P.size,
           STATE: STATE_P.size, BYE: 0}


def frame(kind, session, seq, payload=b""):
    body = HDR.pack(MAGIC, VERSION, kind, session, seq, time.monotonic_ns() // 1000) + payload
    return body + struct.pack("<I", zlib.crc32(body))


def parse(data):
    """(kind, session, seq, payload) of a valid frame, else None (bad frames are dropped)."""
    if len(data) < HDR.size + 4 or zlib.crc32(data[:-4]) != struct.unpack("<I", data[-4:])[0]:
        return None
    magic, version, kind, session, seq, _ts = HDR.unpack_from(data)
    if magic != MAGIC or version != VERSION or len(data) != HDR.size + LENGTHS.get(kind, -99) + 4:
        return None
    return kind, session, seq, data[HDR.size:-4]


class Vehicle:
    """RotorPy's hummingbird. RotorPy's world is z-up and its body FLU, like the rig's;
    its quaternion is [x, y, z, w]. The rig's `rotorpy-hummingbird` airframe numbers and
    spins its motors as RotorPy does: motor i is RotorPy's rotor i."""

    def __init__(self, dt):
        import numpy as np
        from rotorpy.vehicles.multirotor import Multirotor
        from rotorpy.vehicles.hummingbird_params import quad_params
        params = quad_params
        self.np, self.dt = np, dt
        self.lo, self.hi = params["rotor_speed_min"], params["rotor_speed_max"]
        self.quad = Multirotor(params, aero=False, enable_ground=True,
                               integrator_kwargs={"method": "RK45", "first_step": dt})
        self.s = {"x": np.zeros(3), "v": np.zeros(3), "q": np.array([0.0, 0, 0, 1]),
                  "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.zeros(4)}

    def step(self, omega):
        cmd = [min(max(w, self.lo), self.hi) for w in omega]
        self.s = self.quad.step(self.s, {"cmd_motor_speeds": self.np.array(cmd)}, self.dt)

    def state(self):
        s = self.s
        x, y, z, w = (float(v) for v in s["q"])
        motors = [float(w) for w in s["rotor_speeds"]]
        flags = ON_GROUND if s["x"][2] <= 1e-6 and abs(s["v"][2]) < 1e-6 else 0
        return POS | VEL | QUAT | RATES | MOTORS, flags, [*map(float, s["x"]), *map(float, s["v"]),
                                                          w, x, y, z, *map(float, s["w"]),
                                                          0.0, 0.0, 0.0, *motors, *[0.0] * 6]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--listen", default="127.0.0.1:9100", help="HOST:PORT (port 0: any; printed)")
    ap.add_argument("--drop-every", type=int, default=0, help="skip answering every N-th command")
    ap.add_argument("--stop-after", type=float, default=0.0, help="go silent after S seconds of flight")
    ap.add_argument("--idle-timeout", type=float, default=30.0, help="exit after S s without frames")
    a = ap.parse_args()
    host, port = a.listen.rsplit(":", 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, int(port)))
    sock.settimeout(a.idle_timeout)
    print("listening on %s:%d" % sock.getsockname(), flush=True)
    session, seq, vehicle, last_cmd, reply, received, started = None, 0, None, 0, None, 0, None
    while True:
        try:
            data, peer = sock.recvfrom(512)
        except socket.timeout:
            break
        f = parse(data)
        if started and a.stop_after and time.monotonic() - started > a.stop_after:
            continue  # gone silent: the rig must flag LINK_LOST
        if f is None:
            continue
        kind, sess, cseq, payload = f
        if kind == HELLO and sess != session:  # a new session resets the vehicle
            period_ns, motors, _fl, _r, w_min, w_max = HELLO_P.unpack(payload)
            session, vehicle, last_cmd, received, started = sess, Vehicle(period_ns * 1e-9), 0, 0, None
        if sess != session:
            continue
        if kind == BYE:
            break
        if kind == HELLO:
            seq += 1
            reply = frame(HELLO_ACK, session, seq, ACK_P.pack(4, 0, POS | VEL | QUAT | RATES | MOTORS))
        elif kind == COMMAND and cseq > last_cmd:  # a new command: step and answer
            flags, _m, _period_us, *rest = CMD_P.unpack(payload)
            omega = rest[:4] if flags & ARMED else [0.0] * 4  # disarmed: motors stop
            if not flags & INITIAL:
                vehicle.step(omega)
            last_cmd, received = cseq, received + 1
            started = started or time.monotonic()
            mask, vflags, values = vehicle.state()
            seq += 1
            reply = frame(STATE, session, seq, STATE_P.pack(cseq, mask, vflags, *values))
            if a.drop_every and received % a.drop_every == 0:
                continue  # this answer is lost (a re-sent command gets it)
        elif not (kind == COMMAND and cseq == last_cmd and reply):
            continue  # an old command: ignored; a repeated one gets the last answer again
        sock.sendto(reply, peer)
    print("native_client: %d commands" % received, file=sys.stderr)


if __name__ == "__main__":
    main()
