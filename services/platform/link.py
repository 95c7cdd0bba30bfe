"""The platform link (paper section 3, "Communication to the Platform"):
pose set-points to the platform computer and, back, the pose it measured and
what the real sensors mounted on it read - the same UDP transport as the
controller's, in the platform's own (binary) encoding, described as data in
``protocols/profiles/pirajuba/platform.toml``.

* :class:`PlatformLink` - the testbench's side: ``send_setpoint(pose, t)``,
  ``poll()`` -> decoded readings; every rejection counted by kind.
* :class:`PlatformStandIn` - a platform computer stand-in: it "moves" to each
  set-point at once and answers with that pose and with what a stationary IMU
  and compass on it read (gravity only: f = R^T (0, 0, -g), Fossen 2011
  Eq. 2.18 rotation, zero rates).  ``python -m services.platform.link`` runs
  it as its own process.
* ``encode_setpoint`` / ``decode_reading``: the codec alone.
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

from protocols.schema import SampleError
from protocols.wire import Profile, WireError, load_profile
from services.controller_proxy.wire_io import Counters, Inbox, RateLimitedLog, UdpEndpoint

G = 9.80665   # m/s^2, standard gravity


SILENT_AFTER = 2.0     # s of set-points without a reading back: the platform computer is silent
LAG_WARN = 1.0         # s between a reading's t and the set-point's: stamped with another clock


def codec_check(topic, fields: dict, t: float) -> dict:
    """`fields` as the topic takes them at time `t` (SampleError naming the field otherwise)."""
    from services.runtime import codec
    codec.validate(topic, {**fields, "t": t, "seq": 0})
    return fields


def platform_profile(profile: str = "pirajuba", overrides: dict | None = None) -> Profile:
    return load_profile(profile, file="platform.toml", overrides=overrides)


def encode_setpoint(prof: Profile, pose: dict, t: float, seq: int) -> bytes:
    """A set-point frame from PLATFORM_POSE fields (roll, pitch, yaw, heave); saturated to the frame's limits."""
    m = prof.messages["setpoint"]
    return m.encode(m.from_sample(pose, {"t": float(t), "seq": int(seq) % 65536}))


def decode_reading(prof: Profile, data: bytes, endpoint: str = "platform") -> tuple[str, dict, dict]:
    """(message name, sample fields, wire values) of a frame from the platform; raises WireError."""
    m, v = prof.decode(endpoint, data, "receive")
    return m.name, m.to_sample(v), v


class PlatformLink:
    """The testbench's end of the platform link."""

    def __init__(self, prof: Profile | None = None, endpoint: str = "platform", logger=None):
        self.prof = prof or platform_profile()
        e = self.prof.endpoints[endpoint]
        self.endpoint = endpoint
        self.counters = Counters()
        self.log = RateLimitedLog(logger) if logger else RateLimitedLog()
        try:
            self.udp = UdpEndpoint(e.local, e.remote, e.allow, e.max_size, e.max_rate, endpoint, self.counters,
                                   self.log)
        except OSError as err:       # name the address it could not take
            host, port = e.local if e.local else ("?", "?")
            raise OSError(err.errno, f"local {host}:{port}: {err.strerror or err}") from None
        self.inbox = Inbox(self.prof, endpoint, self.udp, "receive", self.counters, self.log)
        self.seq = 0
        self.latest: dict[str, dict] = {}     # message name -> last accepted sample (+ "t" where it has one)

    @property
    def address(self):
        return self.udp.address

    def send_setpoint(self, pose: dict, t: float) -> bool:
        try:
            data = encode_setpoint(self.prof, pose, t, self.seq)
        except WireError as e:
            self.counters.add("encode_error")
            self.log.warn("encode_error", f"platform set-point not sent: {e}")
            return False
        self.seq = (self.seq + 1) % 65536
        return self.udp.send(data)

    def poll(self) -> list[tuple[str, dict, dict]]:
        out = []
        for a in self.inbox.poll():
            s = dict(a.sample)
            if "t" in a.values:
                s["t"] = a.values["t"]
            self.latest[a.message.name] = s
            out.append((a.message.name, s, a.values))
        return out

    def wait(self, timeout: float) -> list:
        got = self.poll()
        if got:
            return got
        r, _, _ = select.select([self.udp.fileno()], [], [], timeout)
        return self.poll() if r else []

    def close(self):
        self.udp.close()


class PlatformStandIn:
    """The platform computer's side: takes set-points, answers pose + sensors."""

    def __init__(self, prof: Profile | None = None, endpoint: str = "platform",
                 bind=("127.0.0.1", 0), peer=None):
        self.prof = prof or platform_profile()
        e = self.prof.endpoints[endpoint]
        self.counters = Counters()
        self.udp = UdpEndpoint(bind, peer or e.local, e.allow, e.max_size, 0.0, endpoint + "-stand-in", self.counters)
        self.inbox = Inbox(self.prof, endpoint, self.udp, "send", self.counters)
        self.seq_pose = 0
        self.seq = 0

    @property
    def address(self):
        return self.udp.address

    @staticmethod
    def sensors_at(roll: float, pitch: float, yaw: float) -> dict:
        """A stationary IMU and compass on a platform at this attitude: specific
        force f_b = R_nb^T (0, 0, -g) (Fossen 2011, Eq. 2.18 ZYX angles)."""
        return {"ax": G * math.sin(pitch), "ay": -G * math.cos(pitch) * math.sin(roll),
                "az": -G * math.cos(pitch) * math.cos(roll), "gx": 0.0, "gy": 0.0, "gz": 0.0,
                "heading": yaw % (2 * math.pi), "pitch": pitch, "roll": roll}

    def service(self) -> int:
        n = 0
        for a in self.inbox.poll():
            if a.message.name != "setpoint":
                continue
            sp, t = a.sample, a.values["t"]
            pf = self.prof.messages["pose_fb"]
            self.udp.send(pf.encode(pf.from_sample(sp, {"seq": self.seq_pose, "status": 0})), a.addr)
            self.seq_pose = (self.seq_pose + 1) % 65536
            sm = self.prof.messages["sensors"]
            self.udp.send(sm.encode(sm.from_sample(self.sensors_at(sp["roll"], sp["pitch"], sp["yaw"]), {"t": t})),
                          a.addr)
            n += 1
        return n

    def close(self):
        self.udp.close()


class PlatformBridge:
    """The platform role's use of the link (``[platform.link]`` in the deploy
    config): every pose the role publishes also goes to the platform computer
    as a set-point, and what the platform-mounted sensors read comes back and
    is published as ``platform/sensors/imu`` and ``platform/sensors/compass``
    (the controller_proxy's ``[controller_proxy.wire] sources`` picks them).

    Keys: ``profile`` (default "pirajuba"), ``stand_in`` (true: an in-process
    platform computer stand-in on loopback; false: the real one at
    ``remote``), ``local``, ``remote``, ``allow`` (override the profile's endpoint).
    """

    KEYS = {"profile", "stand_in", "local", "remote", "allow"}

    @classmethod
    def check(cls, cfg: dict, where: str):
        """The ``[platform.link]`` table as (profile, stand_in); ValueError naming the key
        (``hil up`` calls it before any role starts, the role when it opens the link)."""
        from protocols.wire import ProfileError
        from services.controller_proxy.wire_io import AllowList, address_error

        if not isinstance(cfg, dict):
            raise ValueError(f"{where} = {cfg!r}: expected a table")
        extra = set(cfg) - cls.KEYS
        if extra:
            raise ValueError(f"{where}: unknown keys {sorted(extra)}; expected {sorted(cls.KEYS)}")
        stand_in = cfg.get("stand_in", True)
        if not isinstance(stand_in, bool):
            raise ValueError(f"{where}.stand_in = {stand_in!r}: expected true or false")
        ov = {k: cfg[k] for k in ("local", "remote", "allow") if k in cfg}
        if stand_in and "remote" in cfg:
            raise ValueError(f"{where}.remote = {cfg['remote']!r}: the real platform computer's address, used with "
                             "stand_in = false (with the stand-in, it answers on loopback)")
        if stand_in:
            ov["local"] = "127.0.0.1:0"
        try:
            prof = platform_profile(str(cfg.get("profile", "pirajuba")), {"platform": ov} if ov else None)
        except ProfileError as e:
            raise ValueError(f"{where}: {e}") from None
        for e in prof.endpoints.values():
            try:
                AllowList(e.allow)
            except ValueError as err:
                raise ValueError(f"{where}: {err}") from None
            for side, addr in (("local", e.local), ("remote", None if stand_in else e.remote)):
                err = address_error(addr) if addr is not None else None
                if err:
                    raise ValueError(f"{where}.{side} = '{addr[0]}:{addr[1]}': not an address of this network "
                                     f"({err})")
        return prof, stand_in

    def __init__(self, node, cfg: dict, where: str, logger=None):
        from protocols import topics

        prof, stand_in = self.check(cfg, where)
        self.node = node
        self.link = PlatformLink(prof, logger=logger)
        self.stand_in = None
        if stand_in:
            self.stand_in = PlatformStandIn(prof, peer=self.link.address)
            self.link.udp.remote = self.stand_in.address
        self.pubs = {"imu": node.publisher(topics.PLATFORM_IMU), "compass": node.publisher(topics.PLATFORM_COMPASS)}
        self._rejected = 0
        self.readings = 0
        from services.base.common import Throttled
        self.log = logger or logging.getLogger("hil.platform")
        self._odd = Throttled(self.log)
        self._t_heard = None             # monotonic time of the last reading (None: none yet)
        self._t_first = None             # of the first set-point sent
        self._quiet = False              # warned of a silent platform computer
        self._lag_warned = False

    def exchange(self, pose: dict, t: float) -> int:
        """Send the set-point, publish whatever readings have come back; returns how many."""
        self.link.send_setpoint(pose, t)
        if self.stand_in is not None:
            self.stand_in.service()          # loopback: the set-point is in its socket already
        n = 0
        for name, s, v in self.link.poll():
            if name != "sensors":
                continue
            ts = float(s.get("t", t))
            try:       # both samples or neither (a reading the topics refuse, e.g. a t no run has)
                imu = codec_check(self.pubs["imu"].topic, {k: s[k] for k in ("ax", "ay", "az", "gx", "gy", "gz")}
                                  | {"valid": True}, ts)
                compass = codec_check(self.pubs["compass"].topic, {"heading": s["heading"] % (2 * math.pi),
                                                                   "pitch": s["pitch"], "roll": s["roll"],
                                                                   "valid": True}, ts)
            except SampleError as e:
                self.link.counters.add("out_of_range")
                self._odd(f"platform reading refused: {e}")
                continue
            self.pubs["imu"].put(imu, ts)
            self.pubs["compass"].put(compass, ts)
            n += 1
        self.readings += n
        self._watch(n, t, ts if n else None)
        rj = self.link.counters.rejected
        if rj != self._rejected:
            self.node.health.add_rejected(rj - self._rejected)
            self._rejected = rj
        return n

    def _watch(self, n: int, t: float, ts: float | None) -> None:
        """Say when the platform computer goes silent (or never answers) and when it is
        back, and once when it stamps its readings with another time than the run's:
        the proxy paces sensor messages by t, so a reading stamped t=0 throughout gives
        the controller one IMU frame a run, without a word."""
        now = time.monotonic()
        if self._t_first is None:
            self._t_first = now
        if n:
            if self._quiet:
                self.log.info("the platform computer answers again")
            self._quiet = False
            self._t_heard = now
            if not self._lag_warned and abs(ts - t) > LAG_WARN:
                self._lag_warned = True
                self.log.warning(f"the platform computer stamps its readings t={ts:.3f} s while the run is at "
                                 f"t={t:.3f} s: they must carry the set-point's t (docs/wire-protocol.md), else "
                                 "the controller gets them late or not at all")
            return
        since = self._t_heard if self._t_heard is not None else self._t_first
        if not self._quiet and now - since > SILENT_AFTER:
            self._quiet = True
            what = "has sent no reading since the run began" if self._t_heard is None else \
                f"has sent no reading for {now - since:.1f} s"
            rem = self.link.udp.remote
            at = f" at {rem[0]}:{rem[1]}" if rem else ""
            self.log.warning(f"the platform computer{at} {what}: "
                             "the platform's real sensors reach no one (is it running, and sending to "
                             f"{self.link.address[0]}:{self.link.address[1]}?)")

    def close(self):
        self.link.close()
        if self.stand_in is not None:
            self.stand_in.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.platform.link",
                                description="platform computer stand-in on the platform link")
    p.add_argument("--profile", default="pirajuba")
    p.add_argument("--bind", default="127.0.0.1:0", help="host:port of the platform computer's socket")
    p.add_argument("--peer", default=None, help="host:port of the testbench (default: the profile's)")
    a = p.parse_args(argv)
    from protocols.wire.profile import parse_addr
    from protocols.wire import ProfileError
    try:
        prof = platform_profile(a.profile)
        bind = parse_addr(a.bind, "--bind")
        peer = parse_addr(a.peer, "--peer") if a.peer else None
        st = PlatformStandIn(prof, bind=bind, peer=peer)
    except (ProfileError, OSError) as e:
        print(f"platform stand-in: {e}", file=sys.stderr)
        return 2
    stop = []
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *x: stop.append(1))
    print("PLATFORM-READY " + json.dumps({"udp": list(st.address)}), flush=True)
    try:
        while not stop:
            r, _, _ = select.select([st.udp.fileno()], [], [], 0.2)
            if r:
                st.service()
    finally:
        st.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
