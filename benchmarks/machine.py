"""What the machine a benchmark ran on is, for the figures' sake.

The bus and loop figures depend less on our code than on how fast this
machine wakes a process that sleeps: a Zenoh sample to another process, and
a lockstep step, each wake a thread that idled.  On a virtual machine that
cost ranges from tens of microseconds to a few hundred (nested
virtualization, a guest idle driver that halts at once), and the same code
gives 10x or 30x real time in lockstep.  So each benchmark measures it in the
same run and prints it beside its figures:

- ``wake_p50_us`` / ``wake_p99_us``: one way from one process to another that
  sleeps in a blocking read (a pipe), the other process's CPU idle meanwhile
  (1 ms between pings): the floor under any cross-process hop on this machine;
- ``wake_busy_p50_us``: the same hop when the other process is already awake
  (pings back to back): what a hop costs without the wake-up;
- the CPU model, the guest idle driver (``cpuidle``: ``haltpoll``,
  ``intel_idle``, ...) and its halt-poll window, and whether a hypervisor runs
  under us.
"""
from __future__ import annotations

import os
import platform
import struct
import time
from pathlib import Path

CPUIDLE = Path("/sys/devices/system/cpu/cpuidle")
HALTPOLL_NS = Path("/sys/module/haltpoll/parameters/guest_halt_poll_ns")


def _read(p: Path) -> str | None:
    try:
        return p.read_text().strip()
    except OSError:
        return None


def cpu_model() -> str | None:
    """The CPU's model name (/proc/cpuinfo), or the platform's processor string."""
    text = _read(Path("/proc/cpuinfo")) or ""
    for line in text.splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or None


def hypervisor() -> bool | None:
    """True when the CPU flags say a hypervisor runs under this machine (None: unknown)."""
    text = _read(Path("/proc/cpuinfo"))
    if text is None:
        return None
    for line in text.splitlines():
        if line.startswith("flags"):
            return " hypervisor" in line
    return None


def wake_latency(n: int = 400, gap_s: float = 1e-3) -> dict:
    """One-way process-to-process wake-up through a pipe, in microseconds: a child
    blocks in read(); the parent writes its perf_counter() time (CLOCK_MONOTONIC,
    one clock for both processes); the child writes back the latency.  ``gap_s``
    between pings lets the child's CPU go idle (0: back to back, the child awake)."""
    down_r, down_w = os.pipe()
    up_r, up_w = os.pipe()
    pid = os.fork()
    if pid == 0:            # the child: answer each ping with its one-way latency, until EOF
        try:
            os.close(down_w)
            os.close(up_r)
            pc = time.perf_counter
            while True:
                b = os.read(down_r, 8)
                if len(b) < 8:
                    break
                os.write(up_w, struct.pack("<d", pc() - struct.unpack("<d", b)[0]))
        finally:
            os._exit(0)
    os.close(down_r)
    os.close(up_w)
    lat = []
    try:
        for _ in range(n):
            if gap_s > 0:
                end = time.perf_counter() + gap_s
                while time.perf_counter() < end:   # (spin: this CPU stays awake, the child's idles)
                    pass
            os.write(down_w, struct.pack("<d", time.perf_counter()))
            lat.append(struct.unpack("<d", os.read(up_r, 8))[0])
    finally:
        os.close(down_w)
        os.close(up_r)
        os.waitpid(pid, 0)
    lat.sort()
    return {"p50_us": lat[len(lat) // 2] * 1e6, "p99_us": lat[min(len(lat) - 1, int(0.99 * len(lat)))] * 1e6}


def describe(measure: bool = True) -> dict:
    """The machine's figures (see the module's text); ``measure`` False: only what is read."""
    out: dict = {"cpus": os.cpu_count(), "cpu_model": cpu_model(), "hypervisor": hypervisor(),
                 "python": platform.python_version(), "kernel": platform.release(),
                 "cpuidle": _read(CPUIDLE / "current_driver")}
    poll = _read(HALTPOLL_NS)
    if out["cpuidle"] == "haltpoll" and poll is not None:
        out["halt_poll_ns"] = int(poll) if poll.isdigit() else poll
    if measure:
        idle = wake_latency()
        out["wake_p50_us"], out["wake_p99_us"] = round(idle["p50_us"], 1), round(idle["p99_us"], 1)
        out["wake_busy_p50_us"] = round(wake_latency(gap_s=0.0)["p50_us"], 1)
    return out


def line(m: dict) -> str:
    """One line of what ``describe`` found, for a benchmark's printout."""
    parts = [f"{m.get('cpus')} CPUs", m.get("cpu_model") or "CPU unknown"]
    if m.get("hypervisor"):
        parts.append("under a hypervisor")
    if m.get("cpuidle"):
        idle = f"idle driver {m['cpuidle']}"
        if "halt_poll_ns" in m:
            idle += f" (halt-poll {m['halt_poll_ns']} ns)"
        parts.append(idle)
    text = "machine: " + ", ".join(parts)
    if "wake_p50_us" in m:
        text += (f"; process-to-process wake-up p50 {m['wake_p50_us']:.0f} us (p99 {m['wake_p99_us']:.0f}) "
                 f"from idle, {m['wake_busy_p50_us']:.0f} us awake")
    return text


if __name__ == "__main__":
    print(line(describe()))
