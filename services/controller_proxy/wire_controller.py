"""The reference controller as its own process, speaking only the wire protocol.

``python -m services.controller_proxy.wire_controller --peer JSON`` plays the
vehicle's main unit: it reads the sensor messages of the profile (analog
node, TCM2 compass, IMU, GPS, the base link's operator command), keeps the
latest estimate of the state the control law needs, and at every actuator
node status frame (the control cycle) runs
:class:`~services.controller_proxy.reference.ReferenceController` and sends
the actuator node its ``act_cmd``.  Nothing of the bus is used.

What the law reads, and from where (no speed sensor on board: the speed
loop runs on feed-forward, u = the speed set-point):

==========  =====================================
psi theta phi  TCM2 heading (+ declination), pitch, roll
p q r          IMU angular rate (sensor = body axes)
z              analog node depth channel
u, u_r         speed set-point (feed-forward only)
==========  =====================================

``--peer`` holds the testbench's endpoints (``{"name": {"udp": [host, port]}}``
or ``{"pty": "/dev/pts/N"}``); the controller binds free ports on
``--bind`` (default 127.0.0.1) and prints ``WIRE-READY {json}`` with them.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import select
import signal
import sys
import time

from protocols.wire import ProfileError, WireError, load_profile
from services.controller_proxy.reference import Gains, ReferenceController, Setpoints, wrap_pi
from services.controller_proxy.wire_io import Counters, Inbox, RateLimitedLog, StreamFramer, UdpEndpoint

log = logging.getLogger("hil.wire_controller")
NEUTRAL = {"delta_r": 0.0, "delta_e": 0.0, "delta_a": 0.0, "prop_rps": 0.0}   # fins neutral, propeller stopped


class Estimate:
    """The state the reference controller reads, from the latest sensor messages.
    ``declination`` (rad): true heading = magnetic heading + declination."""

    def __init__(self, declination: float = 0.0):
        self.declination = declination
        self.s = {"z": 0.0, "phi": 0.0, "theta": 0.0, "psi": 0.0, "p": 0.0, "q": 0.0, "r": 0.0,
                  "u": 0.0, "u_r": 0.0}
        self.seen: set[str] = set()

    @staticmethod
    def reads(topic: str) -> bool:
        """Whether ``update`` takes this topic's samples (what the law needs from it)."""
        from protocols.topics import REGISTRY

        if topic in ("simulator/sensors/compass", "simulator/sensors/imu"):
            return True
        return topic in REGISTRY and "depth" in REGISTRY[topic].by_name

    def update(self, topic: str, x: dict) -> None:
        s = self.s
        if topic == "simulator/sensors/compass":
            s["psi"], s["theta"], s["phi"] = wrap_pi(x["heading"] + self.declination), x["pitch"], x["roll"]
        elif topic == "simulator/sensors/imu":
            s["p"], s["q"], s["r"] = x["gx"], x["gy"], x["gz"]
        elif "depth" in x:
            s["z"] = x["depth"]
        else:
            return
        self.seen.add(topic)


class WireController:
    def __init__(self, profile, peers: dict, bind: str = "127.0.0.1", rate: float = 100.0,
                 controller: ReferenceController | None = None, tick_message: str = "act_status",
                 command_message: str = "cmd", actuator_message: str = "act_cmd",
                 declination: float | None = None):
        self.profile = profile
        self.ctrl = controller or ReferenceController()
        self.dt = 1.0 / rate
        self.counters = Counters()
        self.log = RateLimitedLog(log)
        if declination is None:
            declination = math.radians(float(profile.context.get("declination_deg", 0.0)))
        self.est = Estimate(declination)
        self.sp = Setpoints()
        self.tick_message = tick_message
        self.command_message = command_message
        self.act = None
        self.udp: dict[str, UdpEndpoint] = {}
        self.inboxes: dict[str, Inbox] = {}
        self.serial: dict[str, tuple] = {}
        self.seq = 0
        self.cycles = 0
        self._inbox_order: list | None = None
        for name, e in profile.endpoints.items():
            peer = peers.get(name)
            if peer is None:
                continue
            if "pty" in peer:
                port = _open_serial(peer["pty"], e.baud or 9600)
                msgs = [profile.messages[m] for m in e.send]
                self.serial[name] = (port, StreamFramer(msgs, counters=self.counters),
                                     Inbox(profile, name, _NoTransport(), "send", self.counters, self.log))
                continue
            ep = UdpEndpoint((bind, 0), tuple(peer["udp"]), e.allow, e.max_size, 0.0, name,
                             self.counters, self.log)
            self.udp[name] = ep
            if e.send:
                self.inboxes[name] = Inbox(profile, name, ep, "send", self.counters, self.log)
            if actuator_message in e.receive:
                self.act = (ep, profile.messages[actuator_message])
        if self.act is None:
            raise ProfileError(f"no endpoint carries {actuator_message!r} to the testbench")
        #: the sensor topics the profile sends that the law reads: until each has been
        #: seen once, the law does not run (its inputs would be the estimate's zeros: a
        #: start heading south read as north is a hard-over the wrong way)
        self.needed = {tp for name in self.inboxes.keys() | self.serial.keys()
                       for m in profile.endpoints[name].send if m not in (tick_message, command_message)
                       for tp in profile.messages[m].topics if Estimate.reads(tp)}
        self._waiting_said = False

    def addresses(self) -> dict:
        return {n: {"udp": list(ep.address)} for n, ep in self.udp.items()}

    def fds(self) -> list:
        """What to wait on: only the tick's socket - every other message of a
        cycle was sent before the tick and is read when it comes (one wake-up
        per control cycle)."""
        return [self.act[0].fileno()]

    def _handle(self, a) -> bool:
        m = a.message
        if m.name == self.tick_message:
            return True
        if m.name == self.command_message:
            try:
                self.sp = Setpoints.from_command(a.sample)
            except ValueError as e:
                self.counters.add("out_of_range")
                self.log.warn("command", f"operator command refused: {e}")
            return False
        for tp in m.topics:
            self.est.update(tp, a.sample)
        return False

    def _order(self) -> list:
        """The UDP inboxes, sensors first (they were sent before the tick), the tick's last."""
        if self._inbox_order is None:
            tick = self.act_endpoint_name()
            self._inbox_order = sorted(self.inboxes.values(), key=lambda ib: ib.endpoint == tick)
        return self._inbox_order

    def _poll_ready(self, inboxes) -> int:
        """Read the inboxes whose socket holds a datagram (one select, no read of an
        empty socket); returns the ticks among what was read."""
        ready = set(select.select([ib.transport.fileno() for ib in inboxes], [], [], 0)[0])
        ticks = 0
        for ib in inboxes:
            if ib.transport.fileno() in ready:
                for a in ib.poll():
                    ticks += self._handle(a)
        return ticks

    def service(self) -> int:
        """Read everything waiting; run one control cycle per tick. Returns cycles run."""
        ticks = 0
        order = self._order()
        for name, (port, fr, ib) in self.serial.items():
            data = port.read(4096)
            for frame in fr.feed(data) if data else ():
                a = ib.accept(frame)
                if a is not None:
                    ticks += self._handle(a)
        ticks += self._poll_ready(order)
        if ticks and len(order) > 1:
            # what was sent before the tick is in its socket by now (loopback delivers
            # within sendto): look again, so that the cycle uses the step's sensors
            ticks += self._poll_ready(order[:-1])
        for _ in range(ticks):
            self.cycle()
        return ticks

    def act_endpoint_name(self) -> str:
        return self.act[0].name

    def cycle(self) -> None:
        missing = self.needed - self.est.seen
        if missing:
            # the law's inputs are not all known yet: neutral, the law not run (its integrators untouched)
            if not self._waiting_said:
                self._waiting_said = True
                log.info(f"fins neutral, propeller stopped until the first samples of {', '.join(sorted(missing))}")
            cmd = dict(NEUTRAL)
        else:
            s = dict(self.est.s)
            u = self.sp.speed if self.sp.mode == "auto" else 0.0
            s["u"] = s["u_r"] = u
            cmd = self.ctrl.update(s, self.sp, self.dt).as_dict()
            if not all(math.isfinite(v) for v in cmd.values()):
                self.ctrl.reset()
                cmd = dict(NEUTRAL)
        ep, m = self.act
        ctx = {"seq": self.seq}
        self.seq = (self.seq + 1) % 65536
        try:
            data = m.encode(m.from_sample(cmd, ctx))
        except WireError as e:           # a command the message cannot carry: nothing half sent
            self.counters.add("encode_error")
            self.log.warn("encode_error", f"cannot encode {m.name!r} from the law's command {cmd}: {e}")
            return
        ep.send(data)
        self.cycles += 1

    def close(self) -> None:
        for ep in self.udp.values():
            ep.close()
        for port, _, _ in self.serial.values():
            port.close()


class _RawPort:
    """A serial device opened without pyserial (raw mode, non-blocking)."""

    def __init__(self, path: str):
        import os
        import tty
        self._os = os
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)

    def read(self, n: int) -> bytes:
        try:
            return self._os.read(self.fd, n)
        except (BlockingIOError, OSError):
            return b""

    def fileno(self) -> int:
        return self.fd

    def close(self) -> None:
        self._os.close(self.fd)


def _open_serial(path: str, baud: int):
    try:
        import serial   # pyserial: the controller opens the device like any serial port
    except ImportError:
        return _RawPort(path)
    return serial.Serial(path, baud, timeout=0)


class _NoTransport:
    counters = None
    log = None

    def recv(self):
        return []

    def fileno(self):
        return -1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.controller_proxy.wire_controller",
                                description="the reference controller behind the wire protocol")
    p.add_argument("--profile", default="pirajuba", help="profile name or directory (protocols/profiles/)")
    p.add_argument("--peer", required=True, help="JSON: the testbench's endpoints {name: {udp: [host, port]} | {pty: path}}")
    p.add_argument("--bind", default="127.0.0.1", help="address to bind the controller's sockets")
    p.add_argument("--rate", type=float, default=100.0, help="nominal control rate, Hz (dt of the law)")
    p.add_argument("--gains", default=None, help="JSON table of gain overrides")
    p.add_argument("--vehicle-file", default=None, help="vehicle TOML for the speed feed-forward")
    p.add_argument("--no-model", action="store_true", help="skip the vehicle model (linear feed-forward)")
    p.add_argument("--declination-deg", type=float, default=None,
                   help="magnetic declination the navigation corrects for (default: the profile's context)")
    p.add_argument("--log-level", default="WARNING")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from services.base.common import setup_logging
    setup_logging("wire_controller", args.log_level)
    try:
        prof = load_profile(args.profile)
        peers = json.loads(args.peer)
        if not isinstance(peers, dict):
            raise ValueError("--peer: expected a JSON object")
        gains = Gains.from_mapping(json.loads(args.gains) if args.gains else {}, "--gains")
        if not (args.rate > 0 and math.isfinite(args.rate)):
            raise ValueError(f"--rate {args.rate!r}: expected a positive number of Hz")
    except (ProfileError, ValueError) as e:
        log.error(str(e))
        return 2
    cruise = None
    if not args.no_model:
        try:
            from services.simulator.model import VehicleModel
            from services.simulator.vehicle import load_vehicle
            cruise = VehicleModel(load_vehicle(args.vehicle_file)).cruise_rps
            cruise(1.0)     # compile now, not in the first control cycle
        except Exception as e:   # the model is optional here: fall back to the linear feed-forward
            log.warning(f"no vehicle model for the feed-forward ({e}); {gains.rps_per_mps:g} rev/s per m/s")
    stop = []
    for sgn in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sgn, lambda *a: stop.append(1))
    try:
        decl = None if args.declination_deg is None else math.radians(args.declination_deg)
        wc = WireController(prof, peers, args.bind, args.rate, ReferenceController(gains, cruise), declination=decl)
    except (ProfileError, OSError, KeyError, TypeError, ValueError) as e:
        log.error(f"cannot open the wire endpoints: {e}")
        return 2
    print("WIRE-READY " + json.dumps(wc.addresses()), flush=True)
    fds = wc.fds()
    last_report = time.monotonic()
    import os
    parent = os.getppid()
    try:
        while not stop:
            try:
                r, _, _ = select.select(fds, [], [], 0.2)
            except InterruptedError:
                continue
            if r:
                wc.service()
            if os.getppid() != parent:
                log.warning("the testbench process that started this controller is gone: exiting")
                break
            now = time.monotonic()
            if now - last_report > 10.0:
                last_report = now
                log.info(f"cycles {wc.cycles}, counters {dict(wc.counters)}")
    finally:
        wc.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
