"""``hil up``, ``hil run ROLE``, ``hil bench loop`` (see DESIGN.md, issue 3)."""
from __future__ import annotations

import argparse
import importlib
import math
import os
import sys

from services.base.common import OPERATOR_EXAMPLES
from services.base.deploy import HIL_ROLES, rate_error




def check_run_inputs(d, sc, where: str) -> str | None:
    """What the roles will build from the files (deploy `d`, the loaded scenario `sc`
    of file `where`), built once here so that a bad vehicle file or a bad
    [environment], [sensors.*] or [[faults]] table is reported with its file before
    any process starts (None: all good)."""
    from services.simulator.step_rate import check_step_rate, step_rate_note
    from services.simulator.vehicle import VehicleError, load_vehicle

    from services.base.scenario import ScenarioError, check_tables
    from services.base.supervisor import check_role_args
    from services.platform.role import settings as platform_settings

    try:
        load_vehicle(sc.vehicle or d.vehicle_file)
        too_slow = check_step_rate(d.rate, sc.vehicle or d.vehicle_file)   # the simulator's own check
        coarse = step_rate_note(d.rate, sc.vehicle or d.vehicle_file)
    except VehicleError as e:
        return f"{e} (vehicle of {where if sc.vehicle else d.path})"
    if too_slow:
        return f"{too_slow} ({d.path})"
    if coarse:
        print(f"hil up: warning: {coarse} ({d.path})", file=sys.stderr)
    try:     # its [environment], sensor tables and [[faults]], as the base and the simulator build them
        check_tables(sc, d.vehicle_file, d.seed)
    except ScenarioError as e:
        return str(e)
    bad = check_role_args(d)
    if bad:
        return bad
    if "platform" in d.start:
        notes: list[str] = []
        try:     # its rate at most the simulator's step rate (said when a run's --rate caps it)
            platform_settings(d, clock_rate=None if d.rate == d.file_rate else d.rate, notes=notes)
            for note in notes:
                print(f"hil up: warning: {note}", file=sys.stderr)
        except ValueError as e:
            return str(e)
    if "controller_proxy" in d.start:
        return check_controller_proxy(d, sc, where)
    return None


def check_controller_proxy(d, sc=None, where: str | None = None) -> str | None:
    """The [controller_proxy] table as the role reads it (transport, gains, the
    wire table, its profile and endpoints), checked before any role starts; with
    a scenario `sc` (of file `where`), that the wire's base link message can carry
    each of its timed commands, which the proxy would otherwise refuse in the run."""
    from protocols.wire import ProfileError, load_profile
    from services.controller_proxy.reference import Gains
    from services.controller_proxy.wire_proxy import check_messages, command_fault, command_message, wire_config

    cfg = d.role("controller_proxy")
    transport = cfg.get("transport", "bus")
    if transport not in ("bus", "wire"):
        return f"{d.path}: controller_proxy.transport = {transport!r}: expected \"bus\" or \"wire\""
    gains = cfg.get("gains", {})
    if not isinstance(gains, dict):
        return f"{d.path}: controller_proxy.gains = {gains!r}: expected a table"
    try:
        Gains.from_mapping(gains, where=f"{d.path}: controller_proxy.gains")
        if transport == "bus":
            return None
        w = wire_config(cfg, d.path)
    except ValueError as e:
        return str(e)
    try:
        prof = load_profile(w.get("profile", "pirajuba"), overrides=w.get("endpoints"))
    except (ValueError, ProfileError) as e:
        return f"{d.path}: controller_proxy.wire: {e}"
    try:
        check_messages(prof, w, str(d.path))
    except ValueError as e:
        return str(e)
    from services.controller_proxy.wire_io import AllowList, address_error
    for name, e in prof.endpoints.items():
        try:
            AllowList(e.allow)             # its host names resolve, as when the endpoint opens
        except ValueError as err:
            return f"{d.path}: controller_proxy.wire: endpoint {name!r}: {err}"
    m = command_message(prof, w.get("command_message", "cmd"))
    for i, c in enumerate(sc.commands if sc is not None and m is not None else ()):
        why = command_fault(prof, m, {**c.setpoints.as_command(), "t": c.t})
        if why is not None:
            return (f"{where}: commands[{i}] (t = {c.t:g} s, {c.setpoints.mode}): the wire profile "
                    f"{prof.name!r} ({d.path}) cannot carry it: {why}")
    if w.get("controller", "stand_in") == "stand_in":
        return None              # every socket on free loopback ports, the stand-in's too
    for e in prof.endpoints.values():
        for side, addr in (("local", e.local), ("remote", e.remote)):
            err = address_error(addr) if e.transport == "udp" and addr is not None else None
            if err:
                return (f"{d.path}: controller_proxy.wire endpoint {e.name!r}, {side} {addr[0]}:{addr[1]}: "
                        f"not an address of this network ({err})")
    return None


def bound_addresses(d, roles, hosts: bool = False) -> list[tuple[str, str, str, int]]:
    """(role, key, address, port) of every socket that `roles`, run on this machine with deploy `d`,
    bind or listen on outside loopback's own choosing: the wire endpoints of an external
    controller (``[controller_proxy.wire]``), the platform link's local end (``[platform] link``
    with ``stand_in = false``) and, with `hosts` (hil run: the role's Zenoh session on its
    host, see common.lab_options), the role's own ``[hosts]`` address.  The files are
    assumed checked (check_run_inputs); what cannot be read here is left to that check."""
    out: list[tuple[str, str, str, int]] = []
    for role in roles:
        if hosts:
            from services.base.deploy import host_address

            at = host_address(d, role)
            if at is not None:
                out.append((role, *at))
        cfg = d.role(role)
        if role == "controller_proxy" and cfg.get("transport", "bus") == "wire":
            from protocols.wire import load_profile
            from services.controller_proxy.wire_proxy import wire_config

            try:
                w = wire_config(cfg, d.path)
                if w.get("controller", "stand_in") == "stand_in":
                    continue         # every socket on free loopback ports
                prof = load_profile(w.get("profile", "pirajuba"), overrides=w.get("endpoints"))
            except Exception:
                continue
            given = w.get("endpoints") or {}
            for name, e in prof.endpoints.items():
                if e.transport != "udp" or e.local is None:
                    continue
                key = (f"controller_proxy.wire.endpoints.{name}.local"
                       if isinstance(given.get(name), dict) and "local" in given[name] else
                       f"controller_proxy.wire: the profile {prof.name!r}'s endpoint {name!r}, local")
                out.append((role, key, str(e.local[0]), int(e.local[1])))
        elif role == "platform" and isinstance(cfg.get("link"), dict):
            from services.platform.link import PlatformBridge

            try:
                prof, stand_in = PlatformBridge.check(cfg["link"], f"{d.path}: platform.link")
            except Exception:
                continue
            if stand_in:
                continue             # its stand-in answers on loopback
            for name, e in prof.endpoints.items():
                if e.local is None:
                    continue
                key = ("platform.link.local" if "local" in cfg["link"] else
                       f"platform.link: the profile {prof.name!r}'s endpoint {name!r}, local")
                out.append((role, key, str(e.local[0]), int(e.local[1])))
    return out


def check_local_addresses(d, roles, hosts: bool = False, how: str = "hil up") -> str | None:
    """That every address `roles` bind on this machine (bound_addresses) is one of this
    machine's, checked before any role starts: else a message naming the deploy file, the
    key and the address, with a hint (None: all are here)."""
    from services.base.deploy import foreign_address
    from services.runtime.session import NOT_HERE_HINT

    for role, key, host, port in bound_addresses(d, roles, hosts):
        why = foreign_address(host)
        if why is None:
            continue
        hint = NOT_HERE_HINT.split(": ", 1)[1].replace("this role", role)
        where = (f"hil up starts every role of roles.start on this machine; on a lab, start each role on "
                 f"its own host: hil run {role} --config {d.path}" if how == "hil up" else
                 f"start {role} on the host that has that address, or give --listen/--connect")
        return f"{d.path}: {key} = '{host}:{port}': {why}: {hint} ({where})"
    return None


def _absolute(path: str | None) -> str | None:
    """A path of the command line made absolute: the roles and the report agree on it."""
    return os.path.abspath(os.path.expanduser(path)) if path else path


def _check_writable_dir(path: str, what: str) -> str | None:
    """Create `path` (a directory) if need be; a message when that is not possible."""
    if os.path.exists(path) and not os.path.isdir(path):
        return f"{what} {path}: is a file, not a folder"
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        return f"{what} {path}: cannot create it ({e.strerror or e})"
    if not os.access(path, os.W_OK):
        return f"{what} {path}: not writable"
    return None


def _check_writable_file(path: str, what: str) -> str | None:
    """That file `path` can be written at the end of the run (tried now, left as it was)."""
    if os.path.isdir(path):
        return f"{what} {path}: is a folder; give a file, e.g. {os.path.join(path, 'run.json')}"
    existed = os.path.exists(path)
    try:
        with open(path, "a"):
            pass
    except OSError as e:
        return f"{what} {path}: cannot write it ({e.strerror or e})"
    if not existed:
        os.unlink(path)
    return None


def cmd_up(args) -> int:
    from services.base.deploy import ConfigError, load_deploy
    from services.base.scenario import ScenarioError, load_scenario
    from services.base.supervisor import EXIT_CONFIG, Supervisor

    from services.base.common import setup_logging
    from services.base.scenario import parse_scenario
    setup_logging("up", "INFO")
    for name in ("config", "scenario", "report", "run_dir", "record"):
        setattr(args, name, _absolute(getattr(args, name)))
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        print(f"hil up: --duration {args.duration!r}: expected a positive number of seconds", file=sys.stderr)
        return EXIT_CONFIG
    if args.rate is not None and rate_error(args.rate):
        print(f"hil up: {rate_error(args.rate)}", file=sys.stderr)
        return EXIT_CONFIG
    if args.interactive and (args.scenario or args.duration is not None):
        print(f"hil up: --interactive runs until you type quit, without a scenario: drop "
              f"{'--scenario' if args.scenario else '--duration'}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        d = load_deploy(args.config)
        if args.rate is not None:
            d.rate = args.rate
        if args.interactive:       # what the roles build, checked with an empty scenario
            sc = parse_scenario({"duration": 1.0}, "the interactive run", d.vehicle_file)
        else:
            sc = load_scenario(args.scenario, vehicle_file=d.vehicle_file)   # the field, not a child
        where = args.scenario or ("the interactive run" if args.interactive else "the default scenario")
        # every error the files have on their own first (a typo in [environment] must not hide
        # behind a --duration too short), then the --duration against the scenario
        bad = check_run_inputs(d, sc, where)
        if bad is None:     # every address the roles bind here is this machine's, before any starts
            bad = check_local_addresses(d, [r for r in d.start if r in HIL_ROLES])
        if bad is None and args.duration is not None:   # its commands, criteria and faults must fit
            # the shorter run; too short: every refusal says the --duration it needs (Scenario.with_duration)
            sc.with_duration(args.duration, f"{where} with --duration {args.duration:g}", d.vehicle_file)
    except (ConfigError, ScenarioError) as e:
        print(f"hil up: {e}", file=sys.stderr)
        return EXIT_CONFIG
    if bad:
        print(f"hil up: {bad}", file=sys.stderr)
        return EXIT_CONFIG
    if sc.vehicle or d.vehicle_file:     # a vehicle file chosen by name: is the bus named after it?
        from services.base.deploy import vehicle_prefix_note
        from services.simulator.vehicle import load_vehicle

        name = load_vehicle(sc.vehicle or d.vehicle_file).name
        if name != d.vehicle:
            what = f"{where}: vehicle = {str(sc.vehicle)!r}" if sc.vehicle else f"{d.path}: vehicle_file"
            print(f"hil up: warning: {vehicle_prefix_note(d, name, what, f'{d.path}: vehicle')}", file=sys.stderr)
    for path, what in ((args.run_dir, "--run-dir"), (args.record, "--record"),
                       (args.report and os.path.dirname(args.report), "--report: the directory")):
        bad = _check_writable_dir(path, what) if path else None
        if bad:
            print(f"hil up: {bad}", file=sys.stderr)
            return EXIT_CONFIG
    bad = _check_writable_file(args.report, "--report") if args.report else None
    if bad:
        print(f"hil up: {bad}", file=sys.stderr)
        return EXIT_CONFIG
    extra = {}
    if args.rate is not None:
        extra = {"simulator": ["--rate", repr(args.rate)], "controller_proxy": ["--rate", repr(args.rate)],
                 "platform": ["--clock-rate", repr(args.rate)]}     # its pose rate's bound
    sup = Supervisor(d, scenario=args.scenario, duration=args.duration, clock=args.clock or d.clock,
                     headless=args.headless, report=args.report, run_dir=args.run_dir, extra_args=extra,
                     record=args.record, interactive=args.interactive)
    return sup.run()


def cmd_run(args) -> int:
    role = args.role
    try:
        mod = importlib.import_module(f"services.{role}.role")
    except ModuleNotFoundError as e:
        if e.name in (f"services.{role}.role", f"services.{role}"):
            print(f"hil run: role {role!r} is not built yet (no services/{role}/role.py)", file=sys.stderr)
            return 2
        raise
    argv = list(args.role_args)
    if "--" in argv:                 # `hil run ROLE [--config F] -- ARGS`: the separator is ours, not the role's
        argv.remove("--")
    # the deploy file's [ROLE] args, as hil up gives them (before the command line's, which win);
    # {run_dir} is the current directory here
    cfg_path = args.config
    for i, a in enumerate(argv[:-1]):
        if a == "--config":
            cfg_path = argv[i + 1]
    from services.base.deploy import ConfigError, load_deploy
    from services.base.supervisor import check_role_args, fill_run_dir
    try:
        d = load_deploy(cfg_path)
    except ConfigError as e:
        print(f"hil run: {e}", file=sys.stderr)
        return 2
    bad = check_role_args(d)
    if bad:
        print(f"hil run: {bad}", file=sys.stderr)
        return 2
    extra = [fill_run_dir(x, os.getcwd()) for x in d.role(role).get("args", []) or []]
    # the addresses this role will bind here (its [hosts] address when the manifest wires it,
    # its wire endpoints or platform link): this machine's, before the role starts; wiring of
    # its own (the command line's or the deploy file's [ROLE] args) replaces the [hosts] one
    from services.runtime.session import ENV_OPTIONS
    wired = any(a.split("=", 1)[0] in ("--zenoh", "--listen", "--connect", "--lab") for a in extra + argv) or \
        bool(os.environ.get(ENV_OPTIONS))
    bad = check_local_addresses(d, [role], hosts=bool(d.hosts) and not wired, how="hil run")
    if bad:
        print(f"hil run: {bad}", file=sys.stderr)
        return 2
    if extra:
        print(f"hil run: {role} with {d.path}'s {role}.args: {' '.join(extra)}", file=sys.stderr)
        argv = extra + argv
    if args.config:
        argv = ["--config", args.config] + argv
    from services.base.common import call_role
    return call_role(mod.main, role, argv)


def add_commands(sub, bench) -> None:
    p = sub.add_parser("up", help="start every role on this machine and run a scenario",
                       description="Start every HIL role as a supervised process on loopback, wait until all "
                                   "are alive, run the scenario (the shipped default one when none is given), "
                                   "stop everything at its end, on Ctrl-C or SIGTERM.")
    p.add_argument("--config", metavar="FILE", default=None, help="deploy TOML (default deploy/local.toml)")
    p.add_argument("--scenario", metavar="FILE", default=None, help="scenario TOML (default: the shipped one)")
    p.add_argument("--duration", type=float, default=None, help="override the scenario's duration, s")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default=None, help="default: the config's")
    p.add_argument("--rate", type=float, default=None, help="step rate, Hz (default: the config's)")
    p.add_argument("--headless", action="store_true", help="no viewer, no status line (interface saves a recording)")
    p.add_argument("--report", metavar="FILE.json", default=None, help="write the run report here")
    p.add_argument("--run-dir", metavar="DIR", default=None, help="role logs and results (default: a temp dir)")
    p.add_argument("--record", metavar="DIR", default=None, help="also start the recorder, writing MCAP into DIR")
    p.add_argument("--interactive", action="store_true",
                   help="no scenario: type the operator's commands (" + ", ".join(OPERATOR_EXAMPLES)
                        + "); the run ends at quit or Ctrl-D")
    p.set_defaults(func=cmd_up)

    r = sub.add_parser("run", help="start one role, as on a lab machine",
                       description="Start one role in the foreground. Arguments after the role go to it "
                                   "(see `hil run ROLE -- --help`).")
    r.add_argument("role", choices=HIL_ROLES + ("recorder",))
    r.add_argument("--config", metavar="FILE", default=None, help="deploy TOML (default deploy/local.toml)")
    r.add_argument("role_args", nargs=argparse.REMAINDER, help="arguments for the role")
    r.set_defaults(func=cmd_run)

    from services.base import faultcmd
    faultcmd.add_command(sub)

    b = bench.add_parser("loop", help="closed-loop speed (lockstep) and realtime TET over the five processes")
    b.add_argument("--json", action="store_true", help="print the figures as JSON")
    b.add_argument("--quick", action="store_true", help="shorter runs")
    b.set_defaults(func=lambda a: importlib.import_module("benchmarks.bench_loop").main(a))
