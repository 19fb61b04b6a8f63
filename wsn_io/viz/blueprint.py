"""What the viewer shows: the entity paths and timelines, the series styles, the blueprint.

The default layout (:func:`default_blueprint`): on the left the 2D view of ``world/**`` (y up;
the true and odometry trajectories drawn with their whole history up to the time cursor, the
robot arrow at the cursor) above a text log of ``events/packet/**``; on the right a column of
time series. Only the roles in :data:`BLUEPRINT_ROLES` send it, so two processes never fight
over the layout.
"""

from __future__ import annotations

from typing import Any

# Entity paths (stable: tests and users' scripts read them). (S) logged by the sensor node,
# (B) by the base station, (any) by whoever calls the method.
#   world                 static Transform3D scale (1, -1, 1): y up in the 2D view; the data
#                         below it are untouched world coordinates in metres
#   world/reference       LineStrips2D, static: the reference path
#   world/true (S)        Points2D: the true position at every fast slot
#   world/robot (S)       Arrows2D: the true pose at every slot (ROBOT_ARROW_M long)
#   world/odometry (B)    Points2D: the odometry pose at every processed measurement
#   speed/{right,left}/true (S, every slot), .../measured (S, every sample kNT),
#   .../estimated and .../reference (B, every processed measurement): Scalars, rad/s
#   disturbance/true (S), disturbance/estimate (B): Scalars, V
#   voltage/{right,left} (S): Scalars, the applied actions, V
#   events/sensor_trigger (S), events/controller_trigger (B): Scalars 1.0 per trigger
#   events/packet/{sc,ca} (any): TextLog "<event> seq=<seq>", DEBUG sent, INFO delivered,
#                         WARN late/dropped
#   actuator/buffer_depth (S), actuator/dry (S, 1.0 or 0.0 every slot): Scalars
#   actuator/safe_stop (S, 1.0 while the safety watchdog holds the actuator, every slot)
#   events/safe_stop (S, only when the watchdog acts): TextLog "stop (open_loop|dry) at slot
#                         <s>" WARN, "resume (fresh_packet) ..." INFO
#   network/rtt_ms (any), network/gap_m (B, m = k - k_ls of (16)), timing/lateness_ms (S)
#   summary (the demo, once the run is over): TextDocument, static: the run's summary
#                         figures (RerunSink.log_summary; not in ENTITY_PATHS: no core logs it)
ENTITY_PATHS = (
    "world/reference",
    "world/true",
    "world/odometry",
    "world/robot",
    "speed/right/true",
    "speed/right/measured",
    "speed/right/estimated",
    "speed/right/reference",
    "speed/left/true",
    "speed/left/measured",
    "speed/left/estimated",
    "speed/left/reference",
    "disturbance/true",
    "disturbance/estimate",
    "voltage/right",
    "voltage/left",
    "events/sensor_trigger",
    "events/controller_trigger",
    "events/packet/sc",
    "events/packet/ca",
    "actuator/buffer_depth",
    "actuator/dry",
    "actuator/safe_stop",
    "network/rtt_ms",
    "network/gap_m",
    "timing/lateness_ms",
)

# Timelines (log_time is off, so these are the only ones): ``wall``, a timestamp (the
# caller's CLOCK_MONOTONIC ns plus a fixed offset to UNIX time, captured per sink); ``sample``,
# the sample index k; ``slot``, the fast slot index (k N for sample-rate data). Packet events
# carry only ``wall``.
TIMELINES = ("wall", "sample", "slot")
BLUEPRINT_ROLES = frozenset({"base", "demo"})


def _history_ranges() -> Any:
    import rerun.blueprint as rrb

    return rrb.VisibleTimeRanges(
        [
            rrb.VisibleTimeRange(
                tl,
                start=rrb.TimeRangeBoundary.infinite(),
                end=rrb.TimeRangeBoundary.cursor_relative(),
            )
            for tl in TIMELINES
        ]
    )


def default_blueprint() -> Any:
    """The default layout (see the module docstring): world view left, time series right.

    The 2D view fits its bounds to the scene (the reference path is static, so the whole
    path is in view from the start)."""
    import rerun.blueprint as rrb

    world = rrb.Spatial2DView(
        name="world (m)",
        origin="/",
        contents=["world/**"],
        overrides={
            "/world/true": _history_ranges(),
            "/world/odometry": _history_ranges(),
        },
    )
    packets = rrb.TextLogView(name="packets", origin="events/packet")
    # The demo's summary figures (RerunSink.log_summary), once the run is over.
    summary = rrb.TextDocumentView(name="run summary", origin="summary")
    series = [
        rrb.TimeSeriesView(name="right wheel speed (rad/s)", origin="speed/right"),
        rrb.TimeSeriesView(name="left wheel speed (rad/s)", origin="speed/left"),
        rrb.TimeSeriesView(name="disturbance (V)", origin="disturbance"),
        rrb.TimeSeriesView(name="voltage (V)", origin="voltage"),
        rrb.TimeSeriesView(
            name="buffer depth, RTT (ms), lateness (ms)",
            origin="/",
            contents=["actuator/buffer_depth", "network/rtt_ms", "timing/lateness_ms"],
        ),
        rrb.TimeSeriesView(
            name="events",
            origin="/",
            contents=[
                "events/sensor_trigger",
                "events/controller_trigger",
                "actuator/dry",
                "actuator/safe_stop",
                "network/gap_m",
            ],
        ),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(world, packets, summary, row_shares=[4, 1, 1]),
            rrb.Vertical(*series),
            column_shares=[1, 1],
        ),
        # Following: the time cursor at the newest data, so a saved run opens on the whole
        # trajectory and a live one follows the robot.
        rrb.TimePanel(timeline="wall", play_state="following"),
        collapse_panels=False,
    )


def _styles() -> dict[str, Any]:
    """Static style of each entity, logged once when it first gets data."""
    import rerun as rr

    green, blue, orange, grey = (44, 160, 44), (31, 119, 180), (255, 127, 14), (110, 110, 110)
    red, purple = (214, 39, 40), (148, 103, 189)

    def line(name: str, color: tuple[int, int, int], step: bool = False) -> Any:
        return rr.SeriesLines(
            names=name,
            colors=[color],
            widths=1.5,
            interpolation_mode="StepAfter" if step else None,
        )

    def points(name: str, color: tuple[int, int, int], marker: str, size: float = 4.0) -> Any:
        return rr.SeriesPoints(names=name, colors=[color], markers=marker, marker_sizes=size)

    s: dict[str, Any] = {
        "world/true": rr.Points2D.from_fields(radii=0.004, colors=[green]),
        "world/odometry": rr.Points2D.from_fields(radii=0.004, colors=[blue]),
        "world/robot": rr.Arrows2D.from_fields(radii=0.006, colors=[red]),
        "disturbance/true": line("true d", green, step=True),
        "disturbance/estimate": line("estimate d-hat", blue, step=True),
        "voltage/right": line("right u", orange, step=True),
        "voltage/left": line("left u", purple, step=True),
        "events/sensor_trigger": points("sensor sent", green, "Circle"),
        "events/controller_trigger": points("controller sent", blue, "Diamond"),
        "actuator/dry": points("dry slot", red, "Cross", 3.0),
        "actuator/safe_stop": line("safe stop (watchdog)", red, step=True),
        "network/gap_m": points("m (samples since last)", orange, "Square", 3.0),
        "actuator/buffer_depth": line("buffer depth", grey, step=True),
        "network/rtt_ms": points("RTT (ms)", blue, "Circle", 3.0),
        "timing/lateness_ms": line("lateness (ms)", orange),
    }
    for side in ("right", "left"):
        s[f"speed/{side}/true"] = line(f"{side} true", green)
        s[f"speed/{side}/measured"] = points(f"{side} measured", grey, "Circle", 3.0)
        s[f"speed/{side}/estimated"] = line(f"{side} estimated", blue, step=True)
        s[f"speed/{side}/reference"] = line(f"{side} reference", orange, step=True)
    return s



class _LazyStyles:
    """The styles dict, built on first use (importing rerun only when a sink logs)."""

    _d: dict[str, Any] | None = None

    def get(self, path: str) -> Any:
        if self._d is None:
            self._d = _styles()
        return self._d.get(path)


STYLES = _LazyStyles()
