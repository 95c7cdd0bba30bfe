"""The ``hil`` command.

Each area of the testbench contributes its sub-commands through a module with
``add_commands(sub, bench)``: ``sub`` is the top-level sub-parser set,
``bench`` the one under ``hil bench``.  A sub-command sets ``func`` (called
with the parsed args, returns the exit status).

A closed stdout (``hil recording info F | head``) ends any command quietly
with exit status 141 = 128 + SIGPIPE, what a shell reports for a program the
pipe's SIGPIPE ended (so ``set -o pipefail`` scripts see the usual figure).
"""
from __future__ import annotations

import argparse
import importlib
import os
import select
import sys

EXIT_BROKEN_PIPE = 141      # 128 + SIGPIPE

COMMAND_MODULES = (
    "services.simulator.cli",   # vehicle, maneuver, bench dynamics
    "services.runtime.cli",     # topic, bench bus
    "services.base.cli",        # up, run, bench loop
    "services.controller_proxy.cli",  # bench wire
    "services.recorder.cli",    # record, replay, export, report, recording, bench record
    "services.interface.cli",   # dashboard mesh/blueprint, bench dashboard
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hil",
        description="AUV hardware-in-the-loop testbench (AUV Pirajuba by default).",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    bp = sub.add_parser("bench", help="benchmarks that measure and print figures")
    bench = bp.add_subparsers(dest="bench", metavar="BENCH")
    bp.set_defaults(func=lambda a: (bp.print_help(), 2)[1])
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue  # area not built yet
            raise
        mod.add_commands(sub, bench)
    return p


def _run(argv) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if not getattr(args, "func", None):
        p.print_help()
        return 2
    try:
        rc = args.func(args)
    except KeyboardInterrupt:
        return 130
    return int(rc or 0)


def _stdout_gone() -> bool:
    """Whether stdout is a pipe (or socket) whose reader has gone away."""
    try:
        fd = sys.stdout.fileno()
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))
    except (AttributeError, OSError, ValueError):
        return True     # no way to tell: a BrokenPipeError here is most likely stdout's


def main(argv=None) -> int:
    try:
        rc = _run(argv)
        sys.stdout.flush()      # a pipe closed after the last write: fail here, not at exit
        return rc
    except BrokenPipeError:
        if not _stdout_gone():
            raise               # some other pipe or socket: not the reader of our output
        # the reader went away (| head): say nothing, and keep Python's flush at exit
        # from failing again on the same pipe (the standard recipe, Python docs: signal)
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (OSError, ValueError):
            pass
        return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
