"""A minimal role for tests, benchmarks and bus checks.

    python -m services.runtime.probe --role NAME [--zenoh JSON] [--config JSON]
        [--publish SUFFIX --rate HZ] [--echo IN_SUFFIX OUT_SUFFIX] [--period S]

--publish: puts a sample of the registry topic SUFFIX (every field zero /
False / "" except k = step index and t = k/rate) at RATE Hz.
--echo: answers every sample of IN with a sample of OUT carrying the same k
and t (a lockstep stand-in controller).
It runs until SIGTERM/SIGINT, publishing its health at 1 Hz, and prints one
JSON line with its counters on exit.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import time

from protocols import topics
from protocols.schema import Topic

from .clock import RealtimeClock
from .node import Node
from .session import ZenohConfigError, add_zenoh_args, options_from_args

_ZERO = {"float": 0.0, "int": 0, "bool": False, "str": ""}


def blank(topic: Topic) -> dict:
    """Every non-header field of `topic` at its zero value."""
    return {f.name: _ZERO[f.kind] for f in topic.fields if f.name not in ("t", "seq") and not f.optional}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.runtime.probe")
    ap.add_argument("--role", required=True)
    ap.add_argument("--vehicle", default="pirajuba")
    ap.add_argument("--config", default="{}", help="JSON config served by the config queryable")
    ap.add_argument("--publish", metavar="SUFFIX")
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--echo", nargs=2, metavar=("IN", "OUT"))
    ap.add_argument("--count", type=int, default=0, help="stop after publishing N samples (0: run on)")
    add_zenoh_args(ap)
    a = ap.parse_args(argv)
    try:
        config = json.loads(a.config)
        opts = options_from_args(a, a.role)
        pub_topic = topics.REGISTRY[a.publish] if a.publish else None
        echo = (topics.REGISTRY[a.echo[0]], topics.REGISTRY[a.echo[1]]) if a.echo else None
    except (ValueError, KeyError, ZenohConfigError) as e:
        print(f"probe: {e}", file=sys.stderr)
        return 2

    stop = False

    def on_signal(signum, frame):
        nonlocal stop
        stop = True
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    node = Node(a.role, vehicle=a.vehicle, zenoh=opts, config=config, announce="later")
    out = None
    try:
        sub = node.subscribe(echo[0]) if echo else None
        node.announce()              # alive once subscribed
        if echo:
            out = node.publisher(echo[1], block=True)
            tmpl = blank(echo[1])
            node.health.period = 0.0
            while not stop:
                s = sub.get(timeout=0.05)
                if s is not None:
                    node.health.begin()
                    fields = dict(tmpl)
                    if "k" in fields and "k" in s:
                        fields["k"] = s["k"]
                    out.put(fields, s["t"])
                    node.health.end()
                node.health.publish_if_due(s["t"] if s else 0.0)
        elif pub_topic is not None:
            out = node.publisher(pub_topic, block=True)
            fields = blank(pub_topic)
            clock = RealtimeClock(1.0 / a.rate, health=node.health)
            clock.start()
            n = 0
            while not stop and (a.count <= 0 or n < a.count):
                k = clock.wait()
                if "k" in fields:
                    fields["k"] = k
                out.put(fields, k / a.rate)
                n += 1
                node.health.publish_if_due(k / a.rate)
            while not stop and a.count > 0:
                time.sleep(0.05)  # keep the token up until told to stop
        else:
            while not stop:
                time.sleep(0.05)
                node.health.publish_if_due(0.0)
        subs = [s for s in node._subs if hasattr(s, "gaps")]
        print(json.dumps({
            "role": a.role,
            "sent": out.sent if out else 0,
            "received": sum(s.received for s in subs),
            "gaps": sum(s.gaps for s in subs),
            "rejected": sum(s.rejected for s in subs),
            "alive": sorted(node.alive()),
        }), flush=True)
    finally:
        node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
