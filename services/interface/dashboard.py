"""Samples -> Rerun entities (paper §5.2, the results interface).

:class:`Dashboard` turns decoded samples (``protocols.topics``) into Rerun
entities: the vehicle's transform with its hull mesh, fins deflecting on
their shafts, its trajectory, and time series of depth, heading, speed,
attitude, fin angles, propeller rpm and every role's TET and CPU.

It needs no Zenoh session: ``log_sample(topic_suffix, sample, t)`` buffers
a sample, ``flush()`` sends everything buffered in columns (one
``send_columns`` per entity), so a caller logs at its display rate, batched,
and never inside the simulator's step.  The live ``interface`` role and the
recorder's MCAP -> .rrd export both drive it.

Units on screen: metres, m/s, degrees, rpm, milliseconds (TET), percent (CPU).
Inside: SI and radians, as on the bus.
"""
from __future__ import annotations

import logging
import math
import re
import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np
import rerun as rr

from dashboards import blueprint as bp
from dashboards.headings import near_deg
from protocols.schema import SampleError
from protocols.topics import REGISTRY, ROLES, health_topic
from services.runtime.codec import validate

from .mesh import Geometry, Part, geometry_from, platform_mesh, vehicle_mesh

log = logging.getLogger("hil.interface")

RAD2DEG = 180.0 / math.pi

# series styles: path -> (legend name, colour)
_STYLE: dict[str, tuple[str, tuple[int, int, int]]] = {
    f"{bp.DEPTH}/truth": ("depth (truth)", (80, 170, 255)),
    f"{bp.DEPTH}/sensor": ("depth sensor", (255, 170, 60)),
    f"{bp.DEPTH}/setpoint": ("set-point", (200, 200, 200)),
    f"{bp.HEADING}/truth": ("heading (truth)", (80, 170, 255)),
    f"{bp.HEADING}/compass": ("compass (magnetic)", (255, 170, 60)),
    f"{bp.HEADING}/setpoint": ("set-point", (200, 200, 200)),
    f"{bp.SPEED}/water": ("speed through water", (80, 170, 255)),
    f"{bp.SPEED}/surge": ("surge u", (120, 220, 120)),
    f"{bp.SPEED}/gps_sog": ("GPS SOG", (255, 170, 60)),
    f"{bp.SPEED}/dvl_vx": ("DVL vx", (200, 120, 255)),
    f"{bp.SPEED}/setpoint": ("set-point", (200, 200, 200)),
    f"{bp.ATTITUDE}/roll": ("roll", (255, 110, 110)),
    f"{bp.ATTITUDE}/pitch": ("pitch", (110, 200, 255)),
    f"{bp.ATTITUDE}/platform_roll": ("platform roll", (200, 80, 80)),
    f"{bp.ATTITUDE}/platform_pitch": ("platform pitch", (80, 150, 200)),
    f"{bp.FINS}/delta_1": ("fin 1", (230, 80, 60)),
    f"{bp.FINS}/delta_2": ("fin 2", (60, 180, 80)),
    f"{bp.FINS}/delta_3": ("fin 3", (240, 160, 60)),
    f"{bp.FINS}/delta_4": ("fin 4", (90, 140, 240)),
    f"{bp.FINS}/cmd_rudder": ("rudder command", (255, 255, 255)),
    f"{bp.FINS}/cmd_elevator": ("elevator command", (170, 170, 170)),
    f"{bp.RPM}/achieved": ("propeller", (80, 170, 255)),
    f"{bp.RPM}/command": ("command", (200, 200, 200)),
}
_STEP_SERIES = {f"{bp.DEPTH}/setpoint", f"{bp.HEADING}/setpoint", f"{bp.SPEED}/setpoint",
                f"{bp.FINS}/cmd_rudder", f"{bp.FINS}/cmd_elevator", f"{bp.RPM}/command"}
_ROLE_COLORS = [(230, 80, 60), (60, 180, 80), (240, 200, 60), (90, 140, 240), (200, 90, 220), (90, 220, 220)]

#: health of this many roles besides the dashboard's own (a supervisor, a replay, a tool) is drawn;
#: anybody can put health samples on hil/VEHICLE/ANY/health, so the rest are counted, not kept
MAX_OTHER_ROLES = 32
#: a role name the dashboard draws (an entity path component); others' health is rejected
_ROLE_NAME = re.compile(r"[A-Za-z0-9_\-]{1,64}")


@dataclass
class _Series:
    t: list = field(default_factory=list)
    v: list = field(default_factory=list)


@dataclass
class Stats:
    samples: int = 0          # accepted by log_sample
    rejected: int = 0         # failed validation
    ignored: int = 0          # topics the dashboard does not draw
    other_roles: int = 0      # roles outside the dashboard's own whose health is drawn (<= MAX_OTHER_ROLES)
    over_cap: int = 0         # health samples of roles beyond those: counted, not drawn
    holding: int = 0          # health samples published while a role held after its run: not drawn
    decimated: int = 0        # dropped by max_rate
    flushes: int = 0
    rows: int = 0             # rows sent to Rerun
    flush_time: float = 0.0   # s spent in flush(), cumulative
    last_error: str | None = None


class Dashboard:
    """Converts samples into Rerun entities, batched.

    ``recording``: the ``rr.RecordingStream`` to log to (a new one with
    ``application_id`` when None; the caller attaches its sinks: spawn, serve,
    save).  ``vehicle``: what :func:`services.interface.mesh.geometry_from`
    accepts (None: Pirajuba).  ``max_rate``: keep at most this many samples
    per second of simulation time per topic (None: all, for exports).
    ``max_other_roles``: the health of this many roles outside the registry's
    (``protocols.topics.ROLES``) is drawn, the first whose samples validate;
    anybody can put health on any role's key, so the rest are counted
    (``stats.over_cap``) and said once, never kept.
    """

    def __init__(
        self,
        recording: rr.RecordingStream | None = None,
        *,
        vehicle: Any = None,
        application_id: str = "hil_interface",
        recording_id: str | None = None,
        max_rate: float | None = None,
        roles: Iterable[str] = ROLES,
        trail_radius_px: float = 1.5,
        trail_dt: float = 0.2,
        max_other_roles: int = MAX_OTHER_ROLES,
    ):
        if recording is None:
            recording = rr.RecordingStream(application_id, recording_id=recording_id)
        self.rec = recording
        self.geometry: Geometry = vehicle if isinstance(vehicle, Geometry) else geometry_from(vehicle)
        self.parts: list[Part] = vehicle_mesh(self.geometry)
        self.fins = [p for p in self.parts if p.name.startswith("fin_")]
        self.max_rate = None if not max_rate else float(max_rate)
        self.roles = list(roles)
        self.max_other_roles = int(max_other_roles)
        self._others: dict[str, Any] = {}          # role outside self.roles -> its health Topic (capped)
        self.trail_radius_px = trail_radius_px
        self.stats = Stats()
        self._series: dict[str, _Series] = {}
        self._styled: set[str] = set()
        self._pose_t: list[float] = []
        self._pose_xyz: list[tuple[float, float, float]] = []
        self._pose_q: list[tuple[float, float, float, float]] = []   # x y z w
        self._fin_t: list[float] = []
        self._plat_t: list[float] = []
        self._plat_tr: list[tuple[float, float, float]] = []
        self._plat_q: list[tuple[float, float, float, float]] = []
        self._fin_d: list[tuple[float, ...]] = []
        self._trail: list[tuple[float, float, float, float]] = []   # t, x, y, z
        self._trail_last: np.ndarray | None = None
        self.trail_dt = float(trail_dt)
        self._last_kept: dict[str, float] = {}
        self._held: dict[str, tuple] = {}           # topic -> the newest decimated sample
        self._last_state_t: float | None = None
        self._failsafe: bool | None = None
        self._leak: bool | None = None
        self._heading_deg: float | None = None    # last truth heading drawn (unwrapped)
        self._plan: dict[float, tuple] = {}          # operator commands by the time they hold from
        self._hold_t: float | None = None
        self._static_done = False
        self._last_warn = 0.0
        self._suppressed = 0

    # -- static scene ------------------------------------------------------------
    def log_static(self) -> None:
        """The world frame (NED) and the vehicle's meshes; once per recording."""
        rec = self.rec
        # NED: x north (forward), y east (right), z down -> depth grows downwards on screen
        rec.log(bp.WORLD, rr.ViewCoordinates.FRD, static=True)
        rec.log(bp.VEHICLE, rr.TransformAxes3D(0.4), static=True)
        # the body frame (x forward, y starboard, z down), the up axis of the body-frame view
        rec.log(bp.VEHICLE, rr.ViewCoordinates.FRD, static=True)
        for p in self.parts:
            path = f"{bp.VEHICLE}/{p.name}"
            rec.log(path, rr.Mesh3D(vertex_positions=p.vertices, triangle_indices=p.triangles,
                                    vertex_normals=p.normals, albedo_factor=p.color), static=True)
            if not p.name.startswith("fin_"):
                rec.log(path, rr.Transform3D(translation=p.origin), static=True)
        # the motion platform: its own frame (x forward, y right, z down), the top plate and a forward arrow
        rec.log(bp.PLATFORM, rr.ViewCoordinates.FRD, static=True)
        plate = platform_mesh()
        rec.log(bp.PLATFORM_PLATE, rr.Mesh3D(vertex_positions=plate.vertices, triangle_indices=plate.triangles,
                                             vertex_normals=plate.normals, albedo_factor=plate.color), static=True)
        rec.log(f"{bp.PLATFORM_PLATE}/forward", rr.Arrows3D(vectors=[[0.5, 0.0, 0.0]], colors=[(255, 220, 90)]),
                static=True)
        # the fixed base under the plate, to see the tilt against
        h, zb = 0.45, 0.3
        rec.log(f"{bp.PLATFORM}/base", rr.LineStrips3D([[(h, h, zb), (h, -h, zb), (-h, -h, zb), (-h, h, zb), (h, h, zb)]],
                                                       colors=[(120, 140, 170)]), static=True)
        # the fins start undeflected at t = 0 (a viewer with no state yet still sees them on the hull)
        for p in self.fins:
            rec.send_columns(
                f"{bp.VEHICLE}/{p.name}",
                indexes=[rr.TimeColumn(bp.TIMELINE, duration=[0.0])],
                columns=rr.Transform3D.columns(translation=[p.origin], quaternion=[[0.0, 0.0, 0.0, 1.0]]),
            )
        for i, role in enumerate(self.roles):
            c = _ROLE_COLORS[i % len(_ROLE_COLORS)]
            for stat, w in (("p50", 1.0), ("p99", 2.0), ("max", 1.0)):
                rec.log(f"{bp.TET}/{role}/{stat}", rr.SeriesLines(names=f"{role} {stat}", colors=[c], widths=w),
                        static=True)
            rec.log(f"{bp.CPU}/{role}", rr.SeriesLines(names=role, colors=[c]), static=True)
            rec.log(f"{bp.OVERRUNS}/{role}", rr.SeriesLines(names=role, colors=[c]), static=True)
        self._static_done = True

    def send_blueprint(self, window_s: float | None = None) -> None:
        self.rec.send_blueprint(bp.dashboard_blueprint(self.roles, window_s=window_s))

    # -- samples -------------------------------------------------------------------
    def log_sample(self, topic_suffix: str, sample: Mapping[str, Any], t: float | None = None) -> bool:
        """Buffer one sample of topic ``topic_suffix`` (e.g. ``"simulator/state"``,
        or a full key ``hil/pirajuba/simulator/state``) at simulation time ``t``
        (default: the sample's ``t``).  Returns True when it is drawn.

        A sample that does not match its declaration is rejected whole (counted,
        message in ``stats.last_error``); topics with nothing to draw are ignored.
        Nothing reaches Rerun before :meth:`flush`."""
        suffix = topic_suffix
        if suffix.startswith("hil/"):
            parts = suffix.split("/", 2)
            suffix = parts[2] if len(parts) == 3 else suffix
        if suffix in REGISTRY:
            topic = REGISTRY[suffix]
        else:
            # the health of a role outside the registry's (a supervisor, a replay): drawn for the
            # first MAX_OTHER_ROLES of them whose samples validate, counted beyond
            role, sep, name = suffix.partition("/")
            if name != "health" or not self.admits_health(role):
                self.stats.ignored += 1
                return False
            topic = self._others.get(role)
            if topic is None:
                if not _ROLE_NAME.fullmatch(role):
                    self._reject(f"{suffix}: role name {role[:80]!r} is not drawable "
                                 "(letters, digits, '_' and '-', at most 64)")
                    return False
                topic = health_topic(role)   # kept (a slot taken) only once a sample of it validates
        handler = _HANDLERS.get(suffix) or (_health if topic.name == "health" else None)
        if handler is None:
            self.stats.ignored += 1
            return False
        try:
            s = validate(topic, sample)    # (the codec's C path for a clean sample: same result, same errors)
            if t is None:
                t = s["t"]
            t = float(t)
            if not math.isfinite(t):
                raise SampleError(f"{suffix}: time t = {t!r} is not finite")
        except SampleError as e:
            self._reject(str(e))
            return False
        if topic.role not in self._others and suffix not in REGISTRY:
            self._admit(topic)
        name = topic.name
        if name == "health" and s.get("holding"):
            # published after the role's run ended, while it waits to be stopped: an idle
            # loop's timing, not the run's (absent, as in older samples: the run's)
            self.stats.holding += 1
            return False
        if self.max_rate is not None and name != "health" and suffix != "base/command":
            last = self._last_kept.get(suffix)
            # (a thousandth of the interval of slack: sample times are sums of float steps)
            if last is not None and last <= t < last + 0.999 / self.max_rate:
                # kept aside: drawn at the next flush if nothing newer was drawn by then,
                # so the picture always ends on the latest sample (the final state of a run)
                self._held[suffix] = (handler, s, t, topic.role)
                self.stats.decimated += 1
                return False
            self._last_kept[suffix] = t
            self._held.pop(suffix, None)
        return self._draw(handler, s, t, topic.role)

    def admits_health(self, role: str) -> bool:
        """Whether the health of ``role`` is drawn: the registry's roles and up to
        ``max_other_roles`` others (the first whose samples validate).  False
        for a role beyond those: the sample is counted (``stats.over_cap``) and,
        the first time, said once (a warning and an event).  Cheap: a caller
        may ask before it decodes a payload."""
        if role in self._others or f"{role}/health" in REGISTRY:
            return True
        if len(self._others) < self.max_other_roles:
            return True
        self.stats.over_cap += 1
        if self.stats.over_cap == 1:
            msg = (f"health from more than {self.max_other_roles} roles besides the testbench's "
                   f"({role[:40]!r} the first left out): drawing {', '.join(sorted(self._others)[:5])}"
                   f"{', ...' if len(self._others) > 5 else ''} and counting the rest, not drawing them "
                   "(forged health samples?)")
            log.warning("interface: %s", msg)
            t = self._last_state_t if self._last_state_t is not None else 0.0
            self.event(t, msg, "WARN")
        return False

    def _admit(self, topic) -> None:
        """Keep a role outside the registry's (its health validated): its series styled like
        the registry roles' (in the CPU and overrun plots; the TET plot shows the blueprint's roles)."""
        role = topic.role
        self._others[role] = topic
        self.stats.other_roles = len(self._others)
        c = _ROLE_COLORS[(len(self.roles) + len(self._others) - 1) % len(_ROLE_COLORS)]
        for stat, w in (("p50", 1.0), ("p99", 2.0), ("max", 1.0)):
            self.rec.log(f"{bp.TET}/{role}/{stat}", rr.SeriesLines(names=f"{role} {stat}", colors=[c], widths=w),
                         static=True)
        self.rec.log(f"{bp.CPU}/{role}", rr.SeriesLines(names=role, colors=[c]), static=True)
        self.rec.log(f"{bp.OVERRUNS}/{role}", rr.SeriesLines(names=role, colors=[c]), static=True)
        log.info("interface: drawing the health of %s too (not a testbench role)", role)

    def _draw(self, handler, s: dict, t: float, role: str) -> bool:
        try:
            handler(self, s, t, role)
        except SampleError as e:  # a value the dashboard cannot draw; checked before anything is buffered
            self._reject(str(e))
            return False
        self.stats.samples += 1
        return True

    def _draw_held(self) -> None:
        """The newest decimated sample of each topic, if newer than the last drawn."""
        for suffix, (handler, s, t, role) in list(self._held.items()):
            if t > self._last_kept.get(suffix, -math.inf):
                self._last_kept[suffix] = t
                if self._draw(handler, s, t, role):
                    self.stats.decimated -= 1
        self._held.clear()

    def log_samples(self, items: Iterable[tuple[str, Mapping[str, Any]]]) -> int:
        """``log_sample`` for each (topic_suffix, sample); returns how many were drawn."""
        return sum(1 for suffix, s in items if self.log_sample(suffix, s))

    def _reject(self, msg: str) -> None:
        self.stats.rejected += 1
        self.stats.last_error = msg
        now = time.monotonic()
        if now - self._last_warn >= 1.0:
            extra = f" ({self._suppressed} more suppressed)" if self._suppressed else ""
            log.warning("interface: rejected sample: %s%s", msg, extra)
            self._last_warn, self._suppressed = now, 0
        else:
            self._suppressed += 1

    def scalar(self, path: str, t: float, value: float) -> None:
        """Buffer one point of the time series at ``path``."""
        if value is None or not math.isfinite(value):
            return
        s = self._series.get(path)
        if s is None:
            s = self._series[path] = _Series()
        s.t.append(t)
        s.v.append(float(value))

    def event(self, t: float, text: str, level: str = "INFO") -> None:
        """A line in the events log, at simulation time ``t`` (sent at once; rare)."""
        self.rec.send_columns(
            bp.EVENTS, indexes=[rr.TimeColumn(bp.TIMELINE, duration=[t])],
            columns=rr.TextLog.columns(text=[text], level=[level]),
        )

    # -- flush -----------------------------------------------------------------------
    def flush(self, plots: bool = True) -> int:
        """Send what is buffered, one column batch per entity: the vehicle's
        pose, fins and trajectory always, the time series when ``plots``
        (a live caller sends those less often: fewer, larger chunks).
        Returns the number of rows sent."""
        t0 = time.perf_counter()
        if not self._static_done:
            self.log_static()
        rec, rows = self.rec, 0
        if self._held:
            self._draw_held()
        if plots:
            _hold_setpoint(self)
        for path, s in self._series.items():
            if not plots or not s.t:
                continue
            if path not in self._styled:
                self._style(path)
            rec.send_columns(path, indexes=[rr.TimeColumn(bp.TIMELINE, duration=np.asarray(s.t))],
                             columns=rr.Scalars.columns(scalars=np.asarray(s.v)))
            rows += len(s.t)
            s.t.clear()
            s.v.clear()
        if self._pose_t:
            rec.send_columns(bp.VEHICLE, indexes=[rr.TimeColumn(bp.TIMELINE, duration=np.asarray(self._pose_t))],
                             columns=rr.Transform3D.columns(translation=np.asarray(self._pose_xyz),
                                                            quaternion=np.asarray(self._pose_q)))
            rows += len(self._pose_t)
            self._pose_t, self._pose_xyz, self._pose_q = [], [], []
        if self._plat_t:
            rec.send_columns(bp.PLATFORM_PLATE,
                             indexes=[rr.TimeColumn(bp.TIMELINE, duration=np.asarray(self._plat_t))],
                             columns=rr.Transform3D.columns(translation=np.asarray(self._plat_tr),
                                                            quaternion=np.asarray(self._plat_q)))
            rows += len(self._plat_t)
            self._plat_t, self._plat_tr, self._plat_q = [], [], []
        if self._fin_t:
            tc = rr.TimeColumn(bp.TIMELINE, duration=np.asarray(self._fin_t))
            d = np.asarray(self._fin_d)
            for i, p in enumerate(self.fins):
                if i >= d.shape[1]:
                    break
                half = 0.5 * d[:, i]
                # rotation by delta about the fin's outward shaft axis e: q = (e sin(d/2), cos(d/2)), xyzw
                q = np.column_stack([np.outer(np.sin(half), p.axis), np.cos(half)])
                rec.send_columns(f"{bp.VEHICLE}/{p.name}", indexes=[tc],
                                 columns=rr.Transform3D.columns(translation=np.repeat([p.origin], len(half), 0),
                                                                quaternion=q))
            rows += len(self._fin_t)
            self._fin_t, self._fin_d = [], []
        if self._trail:
            rows += self._flush_trail()
        self.stats.flushes += 1
        self.stats.rows += rows
        self.stats.flush_time += time.perf_counter() - t0
        return rows

    def _flush_trail(self) -> int:
        """The trajectory since the last flush as line segments, one per
        ``trail_dt`` of simulation time, each logged at its last point's time
        and starting where the previous one ended (a replay grows it smoothly)."""
        t = np.array([p[0] for p in self._trail])
        pts = np.array([p[1:] for p in self._trail])
        self._trail = []
        # segment boundaries: a new segment when the time crosses a multiple of trail_dt
        cell = np.floor(t / self.trail_dt + 1e-6)   # (slack: sample times are sums of float steps)
        ends = list(np.nonzero(np.diff(cell) != 0)[0]) + [len(t) - 1]
        strips, times, start = [], [], 0
        prev = self._trail_last
        for e in ends:
            seg = pts[start:e + 1]
            if prev is not None:
                seg = np.vstack([prev, seg])
            if len(seg) >= 2:
                strips.append(seg)
                times.append(t[e])
            prev = pts[e]
            start = e + 1
        self._trail_last = prev
        if not strips:
            return 0
        n = len(strips)
        self.rec.send_columns(
            bp.TRAJECTORY, indexes=[rr.TimeColumn(bp.TIMELINE, duration=np.asarray(times))],
            columns=rr.LineStrips3D.columns(strips=strips,
                                            radii=[rr.components.Radius.ui_points(self.trail_radius_px)] * n,
                                            colors=[(255, 220, 90, 255)] * n),
        )
        return n

    def _style(self, path: str) -> None:
        self._styled.add(path)
        st = _STYLE.get(path)
        if st is None:
            return
        name, color = st
        kw = {}
        if path in _STEP_SERIES:
            kw["interpolation_mode"] = "StepAfter"
        self.rec.log(path, rr.SeriesLines(names=name, colors=[color], **kw), static=True)

    def close(self) -> None:
        """Flush what is buffered and the recording's sinks."""
        self.flush()
        self.rec.flush()


# -- per-topic handlers: (dashboard, validated sample, t, publishing role) -------------
def _state(d: Dashboard, s: dict, t: float, role: str) -> None:
    bad = [k for k in ("x", "y", "z", "qw", "qx", "qy", "qz") if not math.isfinite(s[k])]
    if bad:
        raise SampleError(f"simulator/state: field {bad[0]!r} = {s[bad[0]]!r} is not finite")
    if s["qw"] ** 2 + s["qx"] ** 2 + s["qy"] ** 2 + s["qz"] ** 2 < 1e-12:
        raise SampleError("simulator/state: attitude quaternion (qw, qx, qy, qz) is zero")
    if d._last_state_t is not None and t < d._last_state_t:
        # time went back: a new run (or a replay); start a new trajectory strip
        d.flush()
        d._trail_last = None
        d._heading_deg = None
        d._hold_t = None
        d.event(t, f"simulation time went back from {d._last_state_t:.3f} s to {t:.3f} s: new run")
    d._last_state_t = t
    x, y, z = s["x"], s["y"], s["z"]
    d._pose_t.append(t)
    d._pose_xyz.append((x, y, z))
    q = np.array([s["qx"], s["qy"], s["qz"], s["qw"]])
    n = float(np.linalg.norm(q))
    d._pose_q.append(tuple(q / n) if n > 0 else (0.0, 0.0, 0.0, 1.0))
    d._trail.append((t, x, y, z))
    d._fin_t.append(t)
    d._fin_d.append(tuple(s.get(f"delta_{i}", 0.0) for i in range(1, len(d.fins) + 1)))
    d.scalar(f"{bp.DEPTH}/truth", t, z)
    # continuous through north (unwrapped): starts in 0..360, then follows the turns
    d._heading_deg = near_deg(s["psi"], d._heading_deg)
    d.scalar(f"{bp.HEADING}/truth", t, d._heading_deg)
    d.scalar(f"{bp.SPEED}/water", t, s["speed"])
    d.scalar(f"{bp.SPEED}/surge", t, s["u"])
    d.scalar(f"{bp.ATTITUDE}/roll", t, s["phi"] * RAD2DEG)
    d.scalar(f"{bp.ATTITUDE}/pitch", t, s["theta"] * RAD2DEG)
    for i in range(1, 5):
        d.scalar(f"{bp.FINS}/delta_{i}", t, s[f"delta_{i}"] * RAD2DEG)
    d.scalar(f"{bp.RPM}/achieved", t, s["prop_rps"] * 60.0)
    fs = bool(s["failsafe"])
    if d._failsafe is not None and fs != d._failsafe:
        d.event(t, "failsafe engaged: fins neutral, propeller stopped" if fs else "failsafe released",
                "WARN" if fs else "INFO")
    d._failsafe = fs


def _actuators(d: Dashboard, s: dict, t: float, role: str) -> None:
    d.scalar(f"{bp.FINS}/cmd_rudder", t, s["cmd_delta_r"] * RAD2DEG)
    d.scalar(f"{bp.FINS}/cmd_elevator", t, s["cmd_delta_e"] * RAD2DEG)
    d.scalar(f"{bp.RPM}/command", t, s["cmd_prop_rps"] * 60.0)


def _health(d: Dashboard, s: dict, t: float, role: str) -> None:
    d.scalar(f"{bp.TET}/{role}/p50", t, s["tet_p50"] * 1e3)
    d.scalar(f"{bp.TET}/{role}/p99", t, s["tet_p99"] * 1e3)
    d.scalar(f"{bp.TET}/{role}/max", t, s["tet_max"] * 1e3)
    d.scalar(f"{bp.CPU}/{role}", t, s["cpu"] * 100.0)
    if s.get("proc_cpu") is not None and s["proc_cpu"] == s["proc_cpu"]:     # (absent in older samples)
        d.scalar(f"{bp.CPU}/{role}_process", t, s["proc_cpu"] * 100.0)     # every thread of the process
    d.scalar(f"{bp.OVERRUNS}/{role}", t, float(s["overruns"]))


def _depth_sensor(d: Dashboard, s: dict, t: float, role: str) -> None:
    if s["valid"]:
        d.scalar(f"{bp.DEPTH}/sensor", t, s["depth"])


def _compass(d: Dashboard, s: dict, t: float, role: str) -> None:
    if s["valid"]:
        d.scalar(f"{bp.HEADING}/compass", t, near_deg(s["heading"], d._heading_deg))


def _gps(d: Dashboard, s: dict, t: float, role: str) -> None:
    if s["fix"]:
        d.scalar(f"{bp.SPEED}/gps_sog", t, s["sog"])


def euler_to_quaternion(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """Body -> reference rotation of the ZYX Euler angles (roll phi, pitch theta,
    yaw psi; Fossen 2011, Eq. 2.40 as a quaternion), returned x, y, z, w."""
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def _dvl(d: Dashboard, s: dict, t: float, role: str) -> None:
    if s["lock"]:
        d.scalar(f"{bp.SPEED}/dvl_vx", t, s["vx"])


def _analog(d: Dashboard, s: dict, t: float, role: str) -> None:
    leak = bool(s["leak"])
    if leak != d._leak and (leak or d._leak is not None):
        d.event(t, "LEAK ALARM: liquid in the hull (analog node)" if leak else "leak alarm cleared",
                "ERROR" if leak else "INFO")
    d._leak = leak


def _platform(d: Dashboard, s: dict, t: float, role: str) -> None:
    bad = [k for k in ("roll", "pitch", "yaw", "heave") if not math.isfinite(s[k])]
    if bad:
        raise SampleError(f"platform/pose: field {bad[0]!r} = {s[bad[0]]!r} is not finite")
    d._plat_t.append(t)
    d._plat_tr.append((0.0, 0.0, s["heave"]))
    d._plat_q.append(euler_to_quaternion(s["roll"], s["pitch"], s["yaw"]))
    d.scalar(f"{bp.ATTITUDE}/platform_roll", t, s["roll"] * RAD2DEG)
    d.scalar(f"{bp.ATTITUDE}/platform_pitch", t, s["pitch"] * RAD2DEG)


def _command(d: Dashboard, s: dict, t: float, role: str) -> None:
    """Operator set-points.  The base sends a scenario's whole plan ahead (each
    command with the time ``t`` from which it holds) and re-sends it until the
    controller has it: each distinct command is drawn once, and the one in
    force is drawn again at every plot flush so the line reaches "now"."""
    cmd = (s["mode"], s["depth"], s["heading"], s["speed"])
    if d._plan.get(t) == cmd:
        return
    d._plan[t] = cmd
    _draw_setpoint(d, t, cmd)


def _draw_setpoint(d: Dashboard, t: float, cmd) -> None:
    mode, depth, heading, speed = cmd
    if mode == "auto":
        d.scalar(f"{bp.DEPTH}/setpoint", t, depth)
        d.scalar(f"{bp.HEADING}/setpoint", t, near_deg(heading, d._heading_deg))
        d.scalar(f"{bp.SPEED}/setpoint", t, speed)


def _hold_setpoint(d: Dashboard) -> None:
    """The set-point in force at the latest state, drawn at that time."""
    t = d._last_state_t
    if t is None or not d._plan or d._hold_t == t:
        return
    active = [tc for tc in d._plan if tc <= t]
    if active:
        _draw_setpoint(d, t, d._plan[max(active)])
        d._hold_t = t


_HANDLERS = {
    "simulator/state": _state,
    "simulator/actuators": _actuators,
    "simulator/sensors/depth": _depth_sensor,
    "simulator/sensors/compass": _compass,
    "simulator/sensors/gps": _gps,
    "simulator/sensors/dvl": _dvl,
    "simulator/sensors/analog": _analog,
    "platform/pose": _platform,
    "base/command": _command,
}

#: topics the dashboard draws (every role's health too)
DRAWN_TOPICS = tuple(_HANDLERS) + tuple(f"{r}/health" for r in ROLES)


def save_rrd(
    items: Iterable[tuple[str, Mapping[str, Any]]],
    path,
    *,
    vehicle: Any = None,
    application_id: str = "hil_interface",
    recording_name: str | None = None,
    batch: int = 5000,
    roles: Iterable[str] = ROLES,
) -> Stats:
    """Write ``(topic_suffix, sample)`` pairs (in any order, e.g. from an MCAP
    recording) to the .rrd file ``path`` under the live dashboard's blueprint.
    Flushes every ``batch`` samples (large chunks, a compact file).  Bad
    samples are counted in the returned stats, never written."""
    rec = rr.RecordingStream(application_id)
    roles = list(roles)
    rec.save(str(path), default_blueprint=bp.dashboard_blueprint(roles))
    if recording_name:
        rec.send_recording_name(recording_name)
    d = Dashboard(rec, vehicle=vehicle, roles=roles)
    d.log_static()
    n = 0
    try:
        for suffix, sample in items:
            d.log_sample(suffix, sample)
            n += 1
            if n % batch == 0:
                d.flush()
        d.close()
    finally:
        rec.flush()
        rec.disconnect()
    return d.stats
