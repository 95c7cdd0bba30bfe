"""The ``interface`` role: the live Rerun dashboard (paper §5.2).

Subscribes to the truth state, actuator states, sensors, platform pose,
operator commands and every role's health (the testbench's roles and, from
``hil/VEHICLE/*/health``, up to ``dashboard.MAX_OTHER_ROLES`` others: any
process can put samples there, so the rest are counted, not kept), and draws them with
:class:`services.interface.dashboard.Dashboard` under the blueprint of
``dashboards/blueprint.py``: the vehicle in 3D (hull mesh from its geometry,
fins deflecting), its trajectory, time histories, and the real-time health
(TET, CPU Eq. 10) of every role.

Where the pictures go:

* default: spawn a native Rerun viewer; where none can be started (no
  display, no ``rerun`` executable) the role says so and serves the recording
  over gRPC instead, for a viewer on another machine
  (``rerun --connect rerun+http://HOST:PORT/proxy``);
* ``--web``: serve the web viewer (prints the URL to open);
* ``--connect-viewer URL``: stream to a viewer already running elsewhere;
* ``--save FILE.rrd``: write a recording; headless unless ``--spawn``,
  ``--web`` or ``--connect-viewer`` asks for a viewer too.

Samples are taken from the subscribers' queues in the role's loop, which
flushes to Rerun at the display rate (``--rate``, default 25 Hz; plots every
``--plot-rate``), batched; nothing is drawn in Zenoh's callbacks or in the
simulator's step.
"""
from __future__ import annotations

import argparse
import logging
import math
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

from protocols import topics

ROLE = "interface"
EXIT_CONFIG = 2
SAVE_FLUSH_S = 1.0      # s between flushes when only saving (no live viewer)

log = logging.getLogger("hil.interface")


def build_parser() -> argparse.ArgumentParser:
    from services.base.common import add_common_args

    p = argparse.ArgumentParser(prog="hil run interface", description=__doc__.split("\n\n")[0])
    add_common_args(p)
    out = p.add_argument_group("viewer (default: spawn a native viewer)")
    out.add_argument("--web", action="store_true", help="serve the web viewer and print its URL")
    out.add_argument("--web-port", type=int, default=None,
                     help="web viewer HTTP port (default 9090, or a free one if that is taken)")
    out.add_argument("--grpc-port", type=int, default=None,
                     help="gRPC port the viewer connects to (--web, fallback) or the spawned viewer listens on "
                          "(default 9876, or a free one if that is taken)")
    out.add_argument("--bind", default="0.0.0.0", help="address the gRPC server binds (default all)")
    out.add_argument("--connect-viewer", metavar="URL", default=None,
                     help="stream to a running viewer, e.g. rerun+http://192.168.1.20:9876/proxy")
    out.add_argument("--save", metavar="FILE.rrd", default=None, help="write the recording to FILE.rrd")
    out.add_argument("--headless", action="store_true", help="no viewer (only --save / --web / --connect-viewer)")
    out.add_argument("--spawn", action="store_true",
                     help="spawn a native viewer also with --save / --web / --connect-viewer")
    d = p.add_argument_group("display")
    d.add_argument("--rate", type=float, default=None, help="display rate, Hz (default 25)")
    d.add_argument("--plot-rate", type=float, default=None, help="time-series update rate, Hz (default 10)")
    d.add_argument("--max-rate", type=float, default=None,
                   help="at most this many samples per topic per second of simulation time (default 50; 0: all)")
    d.add_argument("--window", type=float, default=None,
                   help="time-series window, s (default 0: the whole run)")
    d.add_argument("--duration", type=float, default=None, help="exit after S s of wall time")
    d.add_argument("--clock", choices=("realtime", "lockstep"), default=None,
                   help="the run's clock (default: the config's); in lockstep the state, the actuator "
                        "states and the platform's pose come in their publishers' batches")
    return p


# -- settings --------------------------------------------------------------------------
_DEFAULTS = {"rate": 25.0, "plot_rate": 10.0, "max_rate": 50.0, "window": 0.0}


def _settings(args, table: dict) -> dict:
    """Display settings from the command line, else the config's [interface]
    table, else the defaults; each checked (a ValueError names the bad one)."""
    out = {}
    for name, default in _DEFAULTS.items():
        v = getattr(args, name)
        where = f"--{name.replace('_', '-')}"
        if v is None:
            v = table.get(name, default)
            where = f"[interface] {name}"
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ValueError(f"{where} = {v!r}: expected a finite number >= 0")
        if name in ("rate", "plot_rate") and v == 0:
            raise ValueError(f"{where} = {v!r}: expected a rate > 0 Hz")
        out[name] = float(v)
    return out


# -- viewer sinks ----------------------------------------------------------------------
def _rerun_executable() -> str | None:
    here = Path(sys.executable).with_name("rerun")
    if here.exists():
        return str(here)
    return shutil.which("rerun")


def _display_available() -> tuple[bool, str]:
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
                                                 or os.environ.get("WAYLAND_SOCKET")):
        return False, "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    return True, ""


def _port_open(port: int, host: str = "127.0.0.1") -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


def spawn_viewer(port: int, timeout: float = 8.0) -> tuple[subprocess.Popen | None, str]:
    """Start a native viewer listening on ``port``; (process, "") or (None, why not)."""
    ok, why = _display_available()
    if not ok:
        return None, why
    exe = _rerun_executable()
    if exe is None:
        return None, "no `rerun` executable found (pip install rerun-sdk puts one next to python)"
    if _port_open(port):
        return None, f"port {port} is taken (a viewer already running? use --connect-viewer)"
    try:
        proc = subprocess.Popen([exe, "--port", str(port)], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    except OSError as e:
        return None, f"cannot start {exe}: {e}"
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            err = (proc.stderr.read() or b"").decode(errors="replace").strip().splitlines()
            return None, f"the viewer exited at once ({err[-1] if err else f'status {proc.returncode}'})"
        if _port_open(port):
            return proc, ""
        time.sleep(0.1)
    proc.terminate()
    return None, f"the viewer did not listen on port {port} within {timeout:.0f} s"


def _bindable(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def pick_port(requested: int | None, default: int, host: str, what: str, say) -> int:
    """``requested`` if given (it must be free: ValueError), else ``default``
    or, when that is taken, a free port (said)."""
    if requested is not None:
        if not (0 < requested < 65536) or not _bindable(host, requested):
            raise ValueError(f"{what} {requested}: cannot listen on {host}:{requested} (in use or not allowed)")
        return requested
    if _bindable(host, default):
        return default
    with socket.socket() as s:
        s.bind((host if ":" not in host else "127.0.0.1", 0))
        port = s.getsockname()[1]
    say(f"{what} {default} is taken; using {port}")
    return port


def _public_uri(uri: str) -> str:
    """The server's URI with a host a person can type (0.0.0.0 -> this host)."""
    host = "127.0.0.1"
    return uri.replace("0.0.0.0", host).replace("[::]", host)


def open_sinks(rec, args, blueprint, say) -> list:
    """Attach the recording's sinks as the options ask; returns them."""
    import rerun as rr

    sinks = []
    if args.save:
        path = Path(args.save)
        path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(path)))
        say(f"saving the recording to {path}")
    if args.connect_viewer:
        sinks.append(rr.GrpcSink(args.connect_viewer))
        say(f"streaming to the viewer at {args.connect_viewer}")
    server_needed = args.web
    want_viewer = args.spawn or not (args.web or args.connect_viewer or args.headless or args.save)
    grpc_port = pick_port(args.grpc_port, 9876, args.bind, "gRPC port", say)
    if want_viewer:
        proc, why = spawn_viewer(grpc_port)
        if proc is not None:
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{grpc_port}/proxy"))
            say(f"spawned the Rerun viewer (pid {proc.pid}, port {grpc_port})")
        else:
            say(f"cannot spawn a Rerun viewer: {why}; serving the recording over gRPC instead")
            server_needed = True
    server = None
    if server_needed:
        server = rr.GrpcServerSink(bind_ip=args.bind, port=grpc_port)
        sinks.append(server)
    rec.set_sinks(*sinks, default_blueprint=blueprint)
    if server is not None:
        uri = _public_uri(server.uri)
        if args.web:
            web_port = pick_port(args.web_port, 9090, "0.0.0.0", "web port", say)
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
            say(f"web viewer: http://127.0.0.1:{web_port}/?url={urllib.parse.quote(uri, safe='')}")
        else:
            say(f"connect a viewer with: rerun --connect {uri}")
    if not sinks:
        say("no viewer and no --save: nothing will be shown (use --save, --web or --connect-viewer)")
    return sinks


# -- the role's inputs ----------------------------------------------------------------------
# what the simulator (state, actuator states) and the platform (pose) batch in lockstep
BATCHED_TOPICS = tuple(t.suffix for t in topics.LOCKSTEP_BATCHED)


class Inputs:
    """Everything the interface draws: one subscription per drawn topic and one to
    every role's health (``hil/VEHICLE/*/health``; anybody can put there: the
    node's subscriber keeps bounded state per key, the dashboard draws up to its
    cap of roles outside the registry and counts the rest).  ``batched`` (lockstep): the
    topics published once a step (BATCHED_TOPICS) from their publishers' batches."""

    def __init__(self, node, vehicle: str, batched: bool = False):
        from .dashboard import DRAWN_TOPICS

        self.subs = [node.subscribe(topics.REGISTRY[s], maxlen=4096, batched=batched and s in BATCHED_TOPICS)
                     for s in DRAWN_TOPICS if not s.endswith("/health")]
        self.health = node.subscribe(f"hil/{vehicle}/*/health", maxlen=1024)
        self.subs.append(self.health)
        self.t_sim = 0.0
        self.run_items = 0        # samples of the run (not health) the last drain took

    def drain(self, dash) -> int:
        """Hand every queued sample to ``dash``; returns how many were drawn."""
        drawn = run = 0
        for sub in self.subs:
            items = sub.drain_items()
            if sub is not self.health:
                run += len(items)
            for item in items:
                drawn += dash.log_sample(item.key, item.sample)
                if item.key.endswith("/simulator/state"):   # (commands carry future times)
                    self.t_sim = float(item.sample["t"])
        self.run_items = run
        return drawn


# -- the role ------------------------------------------------------------------------------
def drawing_line(vehicle: str, st: dict, pose_every: int, plot_every: int, save: str | None = None,
                 live: bool = True) -> str:
    """What the role draws and how often, as it is in its mode: `live` (a viewer), the
    wall-clock rates at which it sends (every ``pose_every``-th tick of ``st['rate']``, the
    plots every ``plot_every``-th); only saving to `save` (headless), what the file holds
    per second of simulation time and how often it is written.  Either way at most
    ``st['max_rate']`` samples of a topic per second of simulation time are kept (Dashboard;
    health and operator commands: every one)."""
    keep = (f"at most {st['max_rate']:g} samples per second of simulation time from each topic "
            f"(health and operator commands: every one)" if st.get("max_rate") else "every sample")
    if not live:
        return (f"saving hil/{vehicle}/... to {save}: {keep}, written to the file every "
                f"{pose_every / st['rate']:g} s of wall time (no live viewer)")
    return (f"drawing hil/{vehicle}/... live at {st['rate'] / pose_every:g} Hz (plots {st['rate'] / plot_every:g} Hz) "
            f"of wall time, {keep}" + (f"; saving the same to {save}" if save else ""))


def presence_event(role: str, alive: bool, run_over: bool) -> tuple[str, str]:
    """(text, level) of the dashboard's event for a role that came up or went: a role gone
    after the simulator's run ended (the base, at the end of its scenario, then every
    role as the run is stopped) is the run's end, not a loss."""
    if alive:
        return f"{role} up", "INFO"
    if run_over:
        return f"{role} gone (after the run's end)", "INFO"
    return f"{role} lost", "WARN"


def closing_lines(stats, subs) -> list[str]:
    """The role's closing summary: samples drawn and rejected, counting both the
    samples its bus subscriptions rejected (not their declaration, not msgpack:
    never handed to the dashboard) and the ones the dashboard rejected."""
    on_bus = sum(sub.rejected for sub in subs)
    rejected = on_bus + stats.rejected
    how = f" ({on_bus} on the bus, {stats.rejected} by the dashboard)" if on_bus and stats.rejected else ""
    lines = [f"stopping: {stats.samples} samples drawn, {rejected} rejected{how}, {stats.decimated} decimated, "
             f"{stats.flushes} flushes, {1e3 * stats.flush_time / max(stats.flushes, 1):.2f} ms per flush"]
    if stats.over_cap:
        lines.append(f"{stats.over_cap} health samples of roles beyond the {stats.other_roles} other roles drawn "
                     "were counted, not drawn")
    # the last one of each subscription that rejected any (each names its key), and the dashboard's
    errors = [e for e in [*(sub.last_error for sub in subs), stats.last_error] if e]
    lines += [f"last rejected sample: {e}" for e in errors]
    return lines


def main(argv: list[str] | None = None) -> int:
    from services.base.common import PresenceLog, Stopper, load_config, setup_logging, zenoh_options

    args = build_parser().parse_args(argv)
    lg = setup_logging(ROLE, args.log_level)
    d = load_config(args, ROLE, lg)
    if d is None:
        return EXIT_CONFIG
    if args.clock:
        d.clock = args.clock
    try:
        st = _settings(args, d.role(ROLE))
    except ValueError as e:
        lg.error(str(e))
        return EXIT_CONFIG

    import rerun as rr

    from dashboards.blueprint import dashboard_blueprint

    from .dashboard import Dashboard
    from .mesh import GeometryError, geometry_from

    vehicle_file = args.vehicle_file or d.vehicle_file
    try:
        geom = geometry_from(vehicle_file)
    except GeometryError as e:
        lg.error(f"vehicle geometry: {e}")
        return EXIT_CONFIG

    stopper = Stopper()
    rec = rr.RecordingStream("hil_interface", recording_id=None)
    blueprint = dashboard_blueprint(window_s=st["window"] or None)
    try:
        sinks = open_sinks(rec, args, blueprint, lg.info)
    except Exception as e:  # a port in use, a bad URL, an unwritable file
        lg.error(f"cannot open the viewer / recording: {type(e).__name__}: {e}")
        return EXIT_CONFIG
    rec.send_recording_name(f"{d.vehicle} HIL run")
    dash = Dashboard(rec, vehicle=geom, max_rate=st["max_rate"] or None)
    dash.log_static()

    from services.runtime.node import Node

    period = 1.0 / st["rate"]
    plot_every = max(1, int(round(st["rate"] / st["plot_rate"])))
    pose_every = 1
    if all(isinstance(k, rr.FileSink) for k in sinks):
        # nobody watches live: flush once a second (fewer, larger chunks: a file ~10x smaller)
        pose_every = plot_every = max(1, int(round(st["rate"] * SAVE_FLUSH_S)))
    config = {"role": ROLE, "vehicle": d.vehicle, **st, "save": args.save, "web": args.web}
    try:
        node = Node(role=ROLE, vehicle=d.vehicle, zenoh=zenoh_options(args, d, ROLE), config=config, announce="later")
    except Exception as e:
        lg.error(f"cannot open the Zenoh session: {type(e).__name__}: {e}")
        return EXIT_CONFIG
    rc = 0
    try:
        inputs = Inputs(node, d.vehicle, batched=d.clock == "lockstep")
        node.announce()      # alive once subscribed
        presence = PresenceLog(node, lg, watch=topics.ROLES)
        node.health.period = period
        node.health.pace = "wall"   # a wall-clock tick in either clock mode: Eq. (10) is real load
        if sinks:           # (none: open_sinks said that nothing will be shown)
            lg.info(drawing_line(d.vehicle, st, pose_every, plot_every, save=args.save,
                                 live=any(not isinstance(k, rr.FileSink) for k in sinks)))
        t_start = time.monotonic()
        next_tick = time.perf_counter()
        tick = 0
        t_sim = 0.0
        rejected_seen = 0
        while not stopper.stop:
            node.health.begin()
            inputs.drain(dash)
            t_sim = inputs.t_sim
            for role, alive, _ in presence.poll():
                dash.event(t_sim, *presence_event(role, alive, presence.run_over))
            if tick % pose_every == 0:
                dash.flush(plots=(tick % plot_every == 0))
            if dash.stats.rejected > rejected_seen:
                node.health.add_rejected(dash.stats.rejected - rejected_seen)
                rejected_seen = dash.stats.rejected
            # active: it drew the run (the closing health sample's rates end at the last such tick,
            # not after the run, when only the roles' health still comes)
            node.health.end(active=inputs.run_items > 0)
            node.health.publish_if_due(t_sim, d.health_interval)
            tick += 1
            if args.duration is not None and time.monotonic() - t_start >= args.duration:
                break
            next_tick += period
            delay = next_tick - time.perf_counter()
            if delay > 0:
                stopper.event.wait(delay)
            else:
                next_tick = time.perf_counter()   # behind: do not burst to catch up
        # whatever is still queued
        inputs.drain(dash)
        for line in closing_lines(dash.stats, inputs.subs):
            lg.info(line)
    except Exception as e:
        lg.error(f"interface failed: {type(e).__name__}: {e}")
        rc = 1
    finally:
        try:
            dash.close()
            rec.flush(timeout_sec=10.0)
            rec.disconnect()
        except RuntimeError as e:            # a sink that could not take the data: say which
            where = f" {args.save}" if args.save else ""
            lg.error(f"cannot finish the dashboard recording{where}: {e} (a full disk, a file size limit? "
                     "the role's log has the writer's own error); what was written before stays readable "
                     "(rerun rrd print --continue-on-error)")
            rc = 1
        finally:
            node.close()
    return rc


if __name__ == "__main__":
    sys.exit(main())
