#!/usr/bin/env python3
"""A quadrotor controller of your own, in Python, flown by the quadrig rig.

    rig run --ctrl-cmd "python3 examples/python/pd_controller.py" --airframe hummingbird

ctrl-proc starts this program and relays each plant state to it over iceoryx2 shared
memory; it answers with the wrench (thrust and body torques). Everything the rig guards
stays in the rig: the handshake, the heartbeats, the timing, the failsafe. The layouts and
services are in docs/abi.md. Needs the `iceoryx2` package at the rig's iceoryx2 version
(0.10): `pip install --only-binary :all: iceoryx2==0.10.0`.

The law: a PD position loop giving a desired acceleration, the thrust vector solved for
thrust and roll/pitch, and a PD attitude loop on the Euler angles.
"""

import ctypes
import math
import os
import sys
import time

import iceoryx2 as iox

# The ABI this program was written for (docs/abi.md). The rig refuses another version at
# the handshake, naming both.
ABI_VERSION = 1

D3 = ctypes.c_double * 3
D4 = ctypes.c_double * 4


class ForeignHello(ctypes.Structure):
    _fields_ = [("abi", ctypes.c_uint32), ("pid", ctypes.c_uint32)]

    @staticmethod
    def type_name() -> str:
        return "quadrig::ForeignHello"


class ForeignRequest(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("periods", ctypes.c_uint64),
        ("steps", ctypes.c_uint64),
        ("t_ns", ctypes.c_uint64),
        ("reset", ctypes.c_uint32),
        ("_pad", ctypes.c_uint32),
        ("h", ctypes.c_double),
        ("mass", ctypes.c_double),
        ("inertia", D3),
        ("g", ctypes.c_double),
        ("pos", D3),
        ("vel", D3),
        ("euler", D3),
        ("euler_rates", D3),
        ("body_rates", D3),
        ("motor_speeds", D4),
        ("ref_pos", D3),
        ("ref_vel", D3),
        ("ref_acc", D3),
        ("ref_yaw", D3),
    ]

    @staticmethod
    def type_name() -> str:
        return "quadrig::ForeignRequest"


class ForeignReply(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("wake_ns", ctypes.c_uint64),
        ("done_ns", ctypes.c_uint64),
        ("wrench", D4),
        ("euler_ref", D3),
    ]

    @staticmethod
    def type_name() -> str:
        return "quadrig::ForeignReply"


assert ctypes.sizeof(ForeignRequest) == 336 and ctypes.sizeof(ForeignReply) == 80


def now_ns() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# Position loop: double pole at -WP; attitude loop: double pole at -WA (rad/s).
WP = float(os.environ.get("PD_POSITION_BANDWIDTH", "1.5"))
WA = float(os.environ.get("PD_ATTITUDE_BANDWIDTH", "12.0"))


def control(r: ForeignRequest):
    """Thrust and body torques for one request (the same every time for the same input)."""
    m, g = r.mass, r.g
    acc = [
        r.ref_acc[i] + WP * WP * (r.ref_pos[i] - r.pos[i]) + 2.0 * WP * (r.ref_vel[i] - r.vel[i])
        for i in range(3)
    ]
    ux, uy = m * acc[0], m * acc[1]
    uz = max(m * (acc[2] + g), 0.1 * m * g)
    u1 = math.sqrt(ux * ux + uy * uy + uz * uz)
    psi = r.ref_yaw[0]
    s, c = math.sin(psi), math.cos(psi)
    phi_d = math.asin(max(-1.0, min(1.0, (ux * s - uy * c) / u1)))
    theta_d = math.atan((ux * c + uy * s) / uz)
    ref = [phi_d, theta_d, psi]
    rate_ref = [0.0, 0.0, r.ref_yaw[1]]
    tau = [
        r.inertia[i]
        * (WA * WA * wrap(ref[i] - r.euler[i]) + 2.0 * WA * (rate_ref[i] - r.euler_rates[i]))
        for i in range(3)
    ]
    return [u1, tau[0], tau[1], tau[2]], ref


def main(law=control) -> int:
    """Serves requests with `law` (a function of one request: wrench and attitude reference)
    until ctrl-proc goes away."""
    prefix = os.environ.get("QUADRIG_FOREIGN_PREFIX")
    if not prefix:
        print("pd_controller: QUADRIG_FOREIGN_PREFIX is not set (ctrl-proc sets it; run this "
              "through `rig run --ctrl-cmd`)", file=sys.stderr)
        return 2
    iox.set_log_level_from_env_or(iox.LogLevel.Warn)
    node = iox.NodeBuilder.new().signal_handling_mode(iox.SignalHandlingMode.Disabled).create(
        iox.ServiceType.Ipc)

    def service(leaf: str) -> "iox.ServiceName":
        return iox.ServiceName.new(f"quadrig/{prefix}/{leaf}")

    # The hello first: its layout never changes, so the rig can always read the version
    # (and ends this program if it is not the rig's own). The publisher is kept for the
    # whole flight: a dropped publisher takes its samples with it.
    hello = node.service_builder(service("foreign/hello")).publish_subscribe(ForeignHello).open()
    hello_publisher = hello.publisher_builder().create()
    hello_publisher.send_copy(ForeignHello(abi=ABI_VERSION, pid=os.getpid()))

    # The data services carry the version in their names: open_or_create, so that a
    # program of another version makes its own and never meets a layout it does not know.
    data = f"v{ABI_VERSION}/foreign"
    requests = node.service_builder(service(f"{data}/request")).publish_subscribe(
        ForeignRequest).open_or_create().subscriber_builder().create()
    request_event = node.service_builder(service(f"{data}/request")).event().open_or_create()
    listener = request_event.listener_builder().create()
    replies = node.service_builder(service(f"{data}/reply")).publish_subscribe(
        ForeignReply).open_or_create().publisher_builder().create()
    reply_event = node.service_builder(service(f"{data}/reply")).event().open_or_create()
    notifier = reply_event.notifier_builder().create()

    parent = os.getppid()
    wait = iox.Duration.from_millis(100)
    while True:
        listener.timed_wait(wait)
        while True:
            sample = requests.receive()
            if sample is None:
                break
            wake = now_ns()
            req = sample.payload().contents
            wrench, ref = law(req)
            seq = req.seq
            sample.delete()
            reply = ForeignReply(seq=seq, wake_ns=wake, wrench=D4(*wrench), euler_ref=D3(*ref))
            reply.done_ns = now_ns()
            replies.send_copy(reply)
            notifier.notify()
        if os.getppid() != parent:
            return 0


if __name__ == "__main__":
    sys.exit(main())
