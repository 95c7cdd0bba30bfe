"""The Zenoh sample schemas and key expressions of the testbench.

Key expressions: ``hil/{vehicle}/{role}/{topic}``; liveliness tokens:
``hil/{vehicle}/alive/{role}``.  Frames: NED inertial, body x forward,
y starboard, z down (SNAME).  Angles in radians, SI units throughout.
"""
from __future__ import annotations

from .schema import B, F, I, S, Registry, Topic

ROLES = ("simulator", "controller_proxy", "platform", "interface", "base", "recorder")


def vehicle_name_problem(v) -> str | None:
    """Why ``v`` cannot be the VEHICLE of the keys hil/VEHICLE/... (one key chunk that names
    one vehicle), or None.  The one rule of a deploy file's ``vehicle``, --vehicle-name and the
    tools' --vehicle."""
    if not isinstance(v, str):
        return f"a name is text, not a {type(v).__name__}"
    if not v:
        return "it is empty"
    if "/" in v:
        return "one key chunk, without '/'"
    if "*" in v:
        return "one vehicle, without a wildcard: a full key hil/*/... reaches every one"
    bad = sorted(set(v) & set("$?#"))
    if bad:
        return f"without {', '.join(repr(c) for c in bad)}: forbidden characters in a key"
    if v != v.strip():
        return "without spaces at its ends"
    return None


def key(vehicle: str, role: str, name: str) -> str:
    return f"hil/{vehicle}/{role}/{name}"


def alive_key(vehicle: str, role: str) -> str:
    return f"hil/{vehicle}/alive/{role}"


def config_key(vehicle: str, role: str) -> str:
    """Queryable that returns a role's configuration (JSON)."""
    return f"hil/{vehicle}/{role}/config"


_FINS = tuple(F(f"delta_{i}", "rad", f"fin {i} deflection (achieved)") for i in range(1, 5))

STATE = Topic("simulator", "state", (
    I("k", "", "simulator step index", ge=0, counts="a step index"),
    F("x", "m", "north"), F("y", "m", "east"), F("z", "m", "down (depth of the origin)"),
    F("phi", "rad", "roll"), F("theta", "rad", "pitch"), F("psi", "rad", "yaw / heading"),
    F("qw", "", "attitude quaternion"), F("qx"), F("qy"), F("qz"),
    F("u", "m/s", "surge, body, over ground"), F("v", "m/s", "sway"), F("w", "m/s", "heave"),
    F("p", "rad/s", "roll rate"), F("q", "rad/s", "pitch rate"), F("r", "rad/s", "yaw rate"),
    F("u_r", "m/s", "surge relative to the water"), F("v_r", "m/s"), F("w_r", "m/s"),
    F("speed", "m/s", "speed through the water"),
    F("alpha", "rad", "angle of attack"), F("beta", "rad", "sideslip angle"),
    *_FINS,
    F("delta_r", "rad", "rudder (achieved, de-mixed)"),
    F("delta_e", "rad", "elevator (achieved, de-mixed)"),
    F("prop_rps", "1/s", "propeller speed (achieved)"),
    F("thrust", "N", "propeller thrust"),
    F("prop_torque", "N*m", "propeller torque"),
    B("failsafe", "actuators held in failsafe"),
), "truth state of the simulated vehicle")

CLOCK = Topic("simulator", "clock", (
    I("k", "", "step index", ge=0, counts="a step index"),
    F("dt", "s", "step period"),
    S("mode", "realtime | lockstep"),
), "simulation clock")

ACTUATOR_STATE = Topic("simulator", "actuators", (
    I("k", "", "the simulator step of these states", ge=0, counts="a step index"),
    *_FINS,
    F("delta_r", "rad"), F("delta_e", "rad"), F("delta_a", "rad"),
    F("prop_rps", "1/s"),
    F("cmd_delta_r", "rad"), F("cmd_delta_e", "rad"), F("cmd_delta_a", "rad"),
    F("cmd_prop_rps", "1/s"),
    F("motor_power", "W"),
    B("failsafe"),
), "achieved actuator states and the commands they follow")

# --- virtual sensors (§4.3) -----------------------------------------------
IMU = Topic("simulator", "sensors/imu", (
    F("ax", "m/s^2", "specific force, sensor x"), F("ay", "m/s^2"), F("az", "m/s^2"),
    F("gx", "rad/s", "angular rate, sensor x"), F("gy", "rad/s"), F("gz", "rad/s"),
    B("valid"),
), "inertial measurement unit")

COMPASS = Topic("simulator", "sensors/compass", (
    F("heading", "rad", "magnetic heading"), F("pitch", "rad"), F("roll", "rad"),
    B("valid"),
), "TCM2-style compass")

GPS = Topic("simulator", "sensors/gps", (
    B("fix", "a valid fix"),
    F("lat", "rad"), F("lon", "rad"), F("alt", "m"),
    F("north", "m", "local north of the origin"), F("east", "m", "local east"),
    F("sog", "m/s", "speed over ground"), F("cog", "rad", "course over ground"),
    I("sats", "", "satellites used"), F("hdop", ""),
), "GPS receiver")

DVL = Topic("simulator", "sensors/dvl", (
    B("lock", "bottom lock"),
    F("vx", "m/s", "velocity over ground, sensor x"), F("vy", "m/s"), F("vz", "m/s"),
    F("altitude", "m", "range to the seabed"),
), "Doppler velocity log")

DEPTH = Topic("simulator", "sensors/depth", (
    F("depth", "m"), F("pressure", "Pa", "absolute pressure"),
    B("valid"),
), "pressure depth sensor")

ANALOG = Topic("simulator", "sensors/analog", (
    F("i_fin_1", "A"), F("i_fin_2", "A"), F("i_fin_3", "A"), F("i_fin_4", "A"),
    F("i_motor", "A"), B("leak", "liquid-level alarm"),
), "analog node: actuator currents and leak alarm")

# --- controller ------------------------------------------------------------
ACTUATOR_CMD = Topic("controller_proxy", "actuators", (
    I("k", "", "the simulator step this command answers", ge=0, counts="a step index"),
    F("delta_r", "rad", "rudder command"),
    F("delta_e", "rad", "elevator command"),
    F("delta_a", "rad", "roll (differential) command"),
    F("prop_rps", "1/s", "propeller speed command"),
    S("source", "reference | wire | manual"),
), "actuator commands from the controller")

# --- operator ---------------------------------------------------------------
COMMAND = Topic("base", "command", (
    S("mode", "idle | auto | manual"),
    F("heading", "rad", "heading set-point (auto)"),
    F("depth", "m", "depth set-point (auto)"),
    F("speed", "m/s", "speed set-point (auto)"),
    F("delta_r", "rad", "direct rudder (manual)"),
    F("delta_e", "rad", "direct elevator (manual)"),
    F("prop_rps", "1/s", "direct propeller speed (manual)"),
), "operator command")

# --- platform ---------------------------------------------------------------
PLATFORM_POSE = Topic("platform", "pose", (
    F("roll", "rad"), F("pitch", "rad"), F("yaw", "rad"),
    F("heave", "m"),
    F("roll_sp", "rad", "set-point before limits"), F("pitch_sp", "rad"), F("yaw_sp", "rad"),
    B("limited", "a workspace limit is active"),
), "motion platform pose")


# --- faults on demand (issue 6) ------------------------------------------------
FAULT = Topic("base", "fault", (
    S("target", "a sensor (imu, compass, gps, dvl, depth, analog), an actuator (rudder, elevator, aileron, prop, "
                "fin_1..fin_4), leak, or all (with kind clear)"),
    S("kind", "sensors: stick | dropout | bias | noisy; actuators: jam | power_loss; leak: leak; any: clear"),
    S("field", "the sample field a bias or noise applies to", optional=True),
    F("value", "", "bias or noise magnitude, SI", optional=True),
    F("duration_s", "s", "how long (absent: until cleared)", optional=True),
    F("t_s", "s", "simulation time to start (absent: now)", optional=True),
), "fault injection command: the operator's, typed at the interactive base")

# A key has one publisher at a time (its seq is followed per key, services/runtime/node.py):
# ``hil fault`` puts on a key of its own, not on base/fault beside the base's count.  Each run of
# it is a new process whose seq starts at 0 again: a subscriber counts that as a publisher's
# restart (a reset), never as samples missing.  Handled by the simulator as base/fault is.
TOOLS = "tools"       # the role chunk of the keys the command-line tools put on (not a role: no process)
TOOL_FAULT = Topic(TOOLS, "fault", FAULT.fields[2:], "fault injection command from the hil fault tool")


def health_topic(role: str) -> Topic:
    """Every role's timing health (paper §5.3, Eq. 10)."""
    return Topic(role, "health", (
        F("period", "s", "nominal loop period"),
        F("tet_p50", "s", "task execution time, median over the window"),
        F("tet_p99", "s"), F("tet_max", "s"),
        F("cpu", "", "CPU use, Eq. (10): TET/T_TS, mean over the window (pace 'input', or period 0: "
                     "the loop's busy share of wall time)"),
        F("cpu_max", "", "CPU use, max over the window (pace 'input': the busy share again)"),
        # (optional: health recorded, or published by a role, before they were declared stays readable)
        F("proc_cpu", "", "the process's CPU time (every thread: Zenoh's, the clock's spin) / wall time, "
                          "over the last health interval; what Eq. (10) leaves out shows here", optional=True),
        F("tet_max_run", "s", "the largest TET of the whole run (tet_max: of the window)", optional=True),
        I("overruns", "", "steps whose deadline was missed, cumulative"),
        I("steps", "", "loop iterations, cumulative"),
        F("rate_in", "1/s", "samples received per second"),
        F("rate_out", "1/s", "samples published per second"),
        I("samples_in", "", "cumulative"), I("samples_out", "", "cumulative"),
        I("gaps", "", "seq gaps seen by this role's subscribers"),
        I("rejected", "", "samples or datagrams rejected"),
        # (optional, as proc_cpu: older recordings, and the recorder's own health, have none)
        I("dropped", "", "samples this role's subscribers' own buffers threw away, cumulative: the role "
                         "fell behind its input (not lost on the bus: that is gaps)", optional=True),
        S("dropped_on", "the subscriptions of those, the most first: 'ROLE/TOPIC N, ...' (empty: none)",
          optional=True),
        # (optional, as the ones above: health recorded before them stays readable; absent: as said)
        S("pace", "what paces the loop: 'wall' (once per period of wall time: a realtime clock, the "
                  "interface's tick; cpu is Eq. (10), an overrun a missed deadline), 'steps' (once per "
                  "simulation step, lockstep: cpu is Eq. (10) of the simulated step, the share of a "
                  "real-time budget, not the machine's load), 'input' (as its input comes, taking the newest "
                  "and skipping what it is behind on: cpu is the loop's busy share of wall time, sum of "
                  "TET / wall over the health interval, at most 1); absent: 'input' when period is 0, "
                  "else not said", optional=True),
        I("window_steps", "", "iterations the window's figures (tet_*, cpu, cpu_max, late_*) cover: the "
                              "last ones (absent: the last 1000 at most)", optional=True),
        F("late_p99", "s", "how late the loop woke up after its deadlines, 99th percentile over the window "
                           "(a realtime clock's loop only): a step can overrun with a small TET when its "
                           "wake-up was late", optional=True),
        F("late_max", "s", "the latest wake-up of the window", optional=True),
        B("holding", "published after the role's run ended, while it waits to be stopped (the simulator "
                     "holding its final state): not the run's figures (absent: false)", optional=True),
        F("wall_s", "s", "the publisher's monotonic clock (time.perf_counter) where proc_cpu's window "
                         "ends: between two samples of one process, the wall time", optional=True),
        F("proc_cpu_s", "s", "the process's CPU time (every thread) at wall_s: between two samples of one "
                             "process, d(proc_cpu_s) / d(wall_s) is its CPU share over that span",
          optional=True),
    ), f"{role} timing health")


HEALTH = {r: health_topic(r) for r in ROLES}

# --- platform-mounted real sensors (issue 4, the platform link: services/platform/link.py) ---
PLATFORM_IMU = Topic("platform", "sensors/imu", IMU.fields[2:], "the real IMU on the motion platform")
PLATFORM_COMPASS = Topic("platform", "sensors/compass", COMPASS.fields[2:], "the real compass on the motion platform")

REGISTRY = Registry([
    STATE, CLOCK, ACTUATOR_STATE, IMU, COMPASS, GPS, DVL, DEPTH, ANALOG,
    ACTUATOR_CMD, COMMAND, PLATFORM_POSE, FAULT, TOOL_FAULT, *HEALTH.values(),
    PLATFORM_IMU, PLATFORM_COMPASS,
])


# Published once a simulation step (the pose: once per state at most) and taken by the followers
# of the loop (platform, interface, base) from their publishers' batches in lockstep (the
# runtime's Publisher batch / Subscriber batched: KEY/@batch); a replay batches them too.
LOCKSTEP_BATCHED = (STATE, ACTUATOR_STATE, PLATFORM_POSE)
