"""The Rerun blueprint of the live dashboard (paper §5.2, results interface).

One function, :func:`dashboard_blueprint`, returns it; the live ``interface``
role and the recorder's MCAP -> .rrd export both use it, so a recording
opens in the same layout as the live view.  The entity paths the dashboard
logs to are named here, once.

Layout: on the left the trajectory in 3D (NED world: x north, y east, z down,
depth increasing downwards on screen, the grid is the sea surface), beside it
the vehicle in its body frame (fins deflecting) or the motion platform's top
plate (a tab), and below the roles' real-time health (TET, CPU, overruns,
events); on the right the time histories of depth, heading (continuous through
north), speed, roll/pitch, fin angles and propeller speed.  Angles are shown in degrees, rpm for the
propeller, TET in milliseconds and CPU in percent (paper §5.3, Eq. 10).
"""
from __future__ import annotations

from typing import Iterable

import rerun as rr
import rerun.blueprint as rrb

from protocols.topics import ROLES

#: the timeline every sample is logged on: simulation time ``t`` (a duration, s)
TIMELINE = "sim_time"

# -- entity paths ---------------------------------------------------------------
WORLD = "world"                        # ViewCoordinates: NED (RIGHT_HAND_Z_DOWN)
VEHICLE = "world/vehicle"              # Transform3D body -> NED; hull, fins, propeller below
TRAJECTORY = "world/trajectory"        # LineStrips3D segments, shown from the start up to the cursor
PLATFORM = "platform"                  # the motion platform (its own frame, not in the world)
PLATFORM_PLATE = "platform/plate"      # Transform3D: roll, pitch, yaw, heave of the top plate
PLOTS = "plots"
DEPTH = "plots/depth"                  # m: truth, sensor
HEADING = "plots/heading"              # deg: truth, compass
SPEED = "plots/speed"                  # m/s: through water, surge, GPS
ATTITUDE = "plots/attitude"            # deg: roll, pitch (vehicle and platform)
FINS = "plots/fins"                    # deg: delta_1..4 achieved, rudder/elevator commands
RPM = "plots/rpm"                      # rpm: achieved, command
HEALTH = "health"
TET = "health/tet"                     # ms: health/tet/{role}/{p50,p99,max}
CPU = "health/cpu"                     # %: health/cpu/{role}
OVERRUNS = "health/overruns"           # count: health/overruns/{role}
EVENTS = "events"                      # TextLog: failsafe, rejected samples, roles


def _history(timeline: str, window_s: float | None) -> rrb.VisibleTimeRange | None:
    if window_s is None:
        return None
    return rrb.VisibleTimeRange(
        timeline,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-float(window_s)),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )


def _plot(origin: str, name: str, timeline: str, window_s: float | None, unit: str) -> rrb.TimeSeriesView:
    kw = {}
    tr = _history(timeline, window_s)
    if tr is not None:
        kw["time_ranges"] = tr
    return rrb.TimeSeriesView(origin=origin, name=f"{name} [{unit}]", **kw)


def dashboard_blueprint(
    roles: Iterable[str] = ROLES,
    *,
    timeline: str = TIMELINE,
    window_s: float | None = None,
    follow_vehicle: bool = False,
    show_platform: bool = False,
) -> rrb.Blueprint:
    """The dashboard's blueprint.

    ``window_s``: show only the last ``window_s`` seconds in the time-series
    panels (live use); ``None`` shows the whole run (recordings).
    ``roles``: whose health to show (one TET series per role and percentile).
    ``follow_vehicle``: the trajectory view's camera tracks the vehicle
    (close up); by default it shows the whole trajectory.
    ``show_platform``: open the motion platform's tab instead of the vehicle's.
    """
    roles = list(roles)
    whole_run = rrb.VisibleTimeRanges(
        rrb.VisibleTimeRange(timeline, start=rrb.TimeRangeBoundary.infinite(),
                             end=rrb.TimeRangeBoundary.cursor_relative())
    )
    view3d = rrb.Spatial3DView(
        origin=WORLD,
        name="Trajectory (NED)",
        # the trajectory is logged as short segments: show every one up to the cursor
        overrides={TRAJECTORY: [rr.LineStrips3D.from_fields(), whole_run]},
        eye_controls=rrb.EyeControls3D(tracking_entity=VEHICLE) if follow_vehicle else None,
        background=(16, 32, 56, 255),
    )
    # the vehicle in its own frame (x forward, y starboard, z down): fins and propeller up close
    body = rrb.Spatial3DView(
        origin=VEHICLE,
        contents=["$origin/**", f"- {TRAJECTORY}"],
        name="Vehicle (body frame)",
        background=(16, 32, 56, 255),
        line_grid=rrb.LineGrid3D(visible=False),
    )
    # the motion platform's top plate (moves the real sensors): pose after its workspace limits
    platform = rrb.Spatial3DView(
        origin=PLATFORM, name="Motion platform", background=(16, 32, 56, 255),
        line_grid=rrb.LineGrid3D(visible=False),
        # behind, to the left of and above the plate (platform frame: x forward, y right, z down)
        eye_controls=rrb.EyeControls3D(position=(-1.5, -1.1, -0.9), look_target=(0.0, 0.0, 0.1)),
    )
    tet_contents = [f"+ $origin/{r}/**" for r in roles]
    health = rrb.Tabs(
        rrb.TimeSeriesView(origin=TET, name="TET [ms]", contents=tet_contents,
                           **({"time_ranges": _history(timeline, window_s)} if window_s else {})),
        rrb.TimeSeriesView(origin=CPU, name="CPU, Eq. (10), and ROLE_process: the process's every thread [%]",
                           **({"time_ranges": _history(timeline, window_s)} if window_s else {})),
        rrb.TimeSeriesView(origin=OVERRUNS, name="Overruns",
                           **({"time_ranges": _history(timeline, window_s)} if window_s else {})),
        rrb.TextLogView(origin=EVENTS, name="Events"),
        name="Real-time health",
    )
    close_up = rrb.Tabs(body, platform, active_tab=1 if show_platform else 0)
    left = rrb.Vertical(rrb.Horizontal(view3d, close_up, column_shares=[2, 1]), health, row_shares=[3, 2])
    right = rrb.Vertical(
        _plot(DEPTH, "Depth", timeline, window_s, "m"),
        _plot(HEADING, "Heading", timeline, window_s, "deg"),
        _plot(SPEED, "Speed", timeline, window_s, "m/s"),
        _plot(ATTITUDE, "Roll / pitch", timeline, window_s, "deg"),
        _plot(FINS, "Fins", timeline, window_s, "deg"),
        _plot(RPM, "Propeller", timeline, window_s, "rpm"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=timeline, state="collapsed"),
        collapse_panels=False,
    )
