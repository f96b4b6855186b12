#!/usr/bin/env python3
"""Reference vehicle for the rig's native protocol (docs/bridges.md, "Native protocol").

Binds to the first session whose HELLO verifies (HMAC-SHA256 with the link key) and
ignores every other HELLO until it ends (BYE, or --session-timeout without a frame of it);
receives COMMANDs, steps a vehicle one period per new command and sends a STATE back. The
protocol needs only the standard library; the vehicle is RotorPy 3.0's Multirotor with its
hummingbird parameters (imported when the first HELLO comes). The key, 64 hex digits, is
QUADRIG_LINK_KEY or a file of it (mode 0600) named by --link-key-file or
QUADRIG_LINK_KEY_FILE; --link-auth none serves unauthenticated, on loopback only.

    native_client.py --listen 127.0.0.1:9100 [--drop-every N] [--stop-after S]
"""
import argparse, hashlib, hmac, ipaddress, json, os, socket, stat, struct, sys, time, zlib

MAGIC, VERSION = b"QRGN", 2
HELLO, HELLO_ACK, COMMAND, STATE, BYE = 1, 2, 3, 4, 5
HDR = struct.Struct("<4sHHIQQ")          # magic, version, kind, session, seq, timestamp_us
HELLO_P = struct.Struct("<QHHIdd")       # period_ns, motors, flags, reserved, w_min, w_max
ACK_P = struct.Struct("<HHIQ")           # motors, reserved, provides (mask bits), challenge
CMD_P = struct.Struct("<HHI4d16f")       # flags, motors, period_us, omega[4], fractions[16]
STATE_P = struct.Struct("<QII26d")       # ack, mask, flags, pos, vel, quat, rates, accel, motors, euler, euler_rates
ARMED, INITIAL = 1, 4                    # COMMAND flags (LOCKSTEP = 2 is informational here)
POS, VEL, QUAT, RATES, MOTORS = 1, 2, 4, 8, 32  # STATE mask bits this vehicle fills
ON_GROUND = 1
LENGTHS = {HELLO: HELLO_P.size, HELLO_ACK: ACK_P.size, COMMAND: CMD_P.size,
           STATE: STATE_P.size, BYE: 0}
TAG, TRAILER = 16, 20                    # MAC tag, then CRC-32: the 20 bytes after the payload


def tag(key, kind, challenge, body):
    """HMAC-SHA256(key, challenge u64 LE || header and payload), first 16 bytes; zeros
    without a key. HELLO and HELLO_ACK are tagged under challenge 0."""
    if key is None:
        return bytes(TAG)
    c = 0 if kind in (HELLO, HELLO_ACK) else challenge
    return hmac.new(key, struct.pack("<Q", c) + body, hashlib.sha256).digest()[:TAG]


def frame(key, challenge, kind, session, seq, payload=b""):
    body = HDR.pack(MAGIC, VERSION, kind, session, seq, time.monotonic_ns() // 1000) + payload
    body += tag(key, kind, challenge, body)
    return body + struct.pack("<I", zlib.crc32(body))


def parse(data):
    """(kind, session, seq, payload) of a well-formed frame, else None (dropped as bad)."""
    if len(data) < HDR.size + TRAILER or zlib.crc32(data[:-4]) != struct.unpack("<I", data[-4:])[0]:
        return None
    magic, version, kind, session, seq, _ts = HDR.unpack_from(data)
    if magic != MAGIC or version != VERSION or len(data) != HDR.size + LENGTHS.get(kind, -99) + TRAILER:
        return None
    return kind, session, seq, data[HDR.size:-TRAILER]


def authentic(key, data, kind, challenge):
    """Whether the frame's tag verifies (always, without a key)."""
    if key is None:
        return True
    return hmac.compare_digest(tag(key, kind, challenge, data[:-TRAILER]), data[-TRAILER:-4])


def read_key(a):
    """The link key: --link-key-file, QUADRIG_LINK_KEY_FILE or QUADRIG_LINK_KEY (64 hex
    digits); a file must be the user's own, mode 0600. None with --link-auth none."""
    env, env_file = os.environ.get("QUADRIG_LINK_KEY"), os.environ.get("QUADRIG_LINK_KEY_FILE")
    if a.link_auth == "none":
        if a.link_key_file:
            sys.exit("native_client: --link-key-file is given with --link-auth none: drop one of them")
        return None
    given = [n for n, v in (("--link-key-file", a.link_key_file), ("QUADRIG_LINK_KEY_FILE", env_file),
                            ("QUADRIG_LINK_KEY", env)) if v]
    if len(given) > 1:
        sys.exit("native_client: the link key is given twice (%s): give one of them" % ", ".join(given))
    if not given:
        sys.exit("native_client: --link-auth key (the default) needs the link key: set QUADRIG_LINK_KEY "
                 "to 64 hex digits, or name a file of them (mode 0600) with --link-key-file or "
                 "QUADRIG_LINK_KEY_FILE; or, on loopback only, --link-auth none")
    path, what, text = a.link_key_file or env_file, "QUADRIG_LINK_KEY", env
    if path:
        st = os.stat(path)
        if st.st_uid != os.geteuid():
            sys.exit("native_client: the link key file %s is owned by uid %d, not by you" % (path, st.st_uid))
        if st.st_mode & 0o077:
            sys.exit("native_client: the link key file %s is mode %04o, open to group or others: "
                     "`chmod 600` it" % (path, stat.S_IMODE(st.st_mode)))
        what, text = "the contents of the link key file %s" % path, open(path).read(256)
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        key = b""
    if len(key) != 32:
        sys.exit("native_client: %s is not a link key: expected 64 hex digits" % what)
    return key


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
    ap.add_argument("--session-timeout", type=float, default=10.0,
                    help="end a bound session after S s without a new frame of it")
    ap.add_argument("--link-auth", choices=["key", "none"], default="key",
                    help="key: HMAC-SHA256 with the link key; none: unauthenticated, loopback only")
    ap.add_argument("--link-key-file", help="file holding the link key, 64 hex digits, mode 0600")
    a = ap.parse_args()
    key = read_key(a)
    host, port = a.listen.rsplit(":", 1)
    if key is None:
        if not ipaddress.ip_address(host).is_loopback:
            sys.exit("native_client: --link-auth none is allowed on a loopback --listen address only, "
                     "and %s is not" % host)
        print("native_client: WARNING: serving unauthenticated (--link-auth none): any process on "
              "this host can command the vehicle", file=sys.stderr)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, int(port)))
    sock.settimeout(0.1)
    print("listening on %s:%d" % sock.getsockname(), flush=True)
    session, peer_of, challenge, seq, vehicle, last_cmd, reply = None, None, 0, 0, None, 0, None
    received, started, last_frame, idle_since, served = 0, None, 0.0, time.monotonic(), []
    dropped = {"unauthenticated": 0, "ignored_hellos": 0, "replayed_hellos": 0, "other_session": 0}
    while time.monotonic() - idle_since < a.idle_timeout:
        if session is not None and time.monotonic() - last_frame > a.session_timeout:
            session = None  # the bound session timed out: another may bind
        try:
            data, peer = sock.recvfrom(512)
        except socket.timeout:
            continue
        idle_since = time.monotonic()
        f = parse(data)
        if started and a.stop_after and time.monotonic() - started > a.stop_after:
            continue  # gone silent: the rig must flag LINK_LOST
        if f is None:
            continue
        kind, sess, cseq, payload = f
        if not authentic(key, data, kind, challenge if session is not None else 0):
            dropped["unauthenticated"] += 1
            continue
        if sess != session or peer != peer_of:
            if kind != HELLO:
                dropped["other_session"] += 1
                continue
            if session is not None:
                dropped["ignored_hellos"] += 1  # bound: every other HELLO is ignored
                continue
            if sess in served:
                dropped["replayed_hellos"] += 1
                continue
            # The first authenticated HELLO binds its session and resets the vehicle.
            period_ns, motors, _fl, _r, w_min, w_max = HELLO_P.unpack(payload)
            session, peer_of, challenge = sess, peer, struct.unpack("<Q", os.urandom(8))[0]
            served = (served + [sess])[-64:]
            vehicle, last_cmd, received, started, reply = Vehicle(period_ns * 1e-9), 0, 0, None, None
            last_frame = time.monotonic()
        if kind == BYE:
            session = None  # the session ended: the next authenticated HELLO may bind
            continue
        if kind == HELLO:
            if reply is None:
                seq += 1
                reply = frame(key, challenge, HELLO_ACK, session, seq,
                              ACK_P.pack(4, 0, POS | VEL | QUAT | RATES | MOTORS, challenge))
        elif kind == COMMAND and cseq > last_cmd:  # a new command: step and answer
            flags, _m, _period_us, *rest = CMD_P.unpack(payload)
            omega = rest[:4] if flags & ARMED else [0.0] * 4  # disarmed: motors stop
            if not flags & INITIAL:
                vehicle.step(omega)
            last_cmd, received, last_frame = cseq, received + 1, time.monotonic()
            started = started or time.monotonic()
            mask, vflags, values = vehicle.state()
            seq += 1
            reply = frame(key, challenge, STATE, session, seq, STATE_P.pack(cseq, mask, vflags, *values))
            if a.drop_every and received % a.drop_every == 0:
                continue  # this answer is lost (a re-sent command gets it)
        elif not (kind == COMMAND and cseq == last_cmd and reply):
            continue  # an old command: ignored; a repeated one gets the last answer again
        sock.sendto(reply, peer)
    print("native_client: %d commands" % received, file=sys.stderr)
    print("native_client: report %s" % json.dumps(dict(commands=received, **dropped)), file=sys.stderr)


if __name__ == "__main__":
    main()
