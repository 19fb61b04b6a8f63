"""The live view of a wall-clock run in Rerun (rerun-sdk 0.41).

* :mod:`~wsn_io.viz.flags`: ``--rerun MODE [ARG]`` and the :class:`RerunSpec`;
* :mod:`~wsn_io.viz.spawn`: servers and a native viewer;
* :mod:`~wsn_io.viz.sink`: :class:`RerunSink`, the control loop's side (enqueue only)
  and the background thread that logs;
* :mod:`~wsn_io.viz.blueprint`: the entity paths, timelines, styles and the layout;
* :mod:`~wsn_io.viz.rrd`: reading .rrd files back.

The modes and the entity paths are described in the README ("The live view in Rerun").
"""

from wsn_io.viz.blueprint import (
    BLUEPRINT_ROLES,
    ENTITY_PATHS,
    TIMELINES,
    default_blueprint,
)
from wsn_io.viz.flags import (
    APP_ID,
    DEFAULT_BIND,
    DEFAULT_CONNECT_URL,
    DEFAULT_VIEWER_PORT,
    MODES,
    ROLES,
    SERVE_PORTS,
    URL_SCHEMES,
    RerunArgError,
    RerunSpec,
    add_rerun_arguments,
    new_recording_id,
    parse_rerun,
    recording_id_from_args,
    spec_from_args,
)
from wsn_io.viz.rrd import Row, open_hint, read_blueprint, read_rrd, rrd_stores
from wsn_io.viz.sink import (
    COLUMNAR_MIN_ROWS,
    PACKET_DIRECTIONS,
    PACKET_EVENTS,
    ROBOT_ARROW_M,
    SUMMARY_PATH,
    Record,
    RefusedRecord,
    RerunSink,
    packet_row,
    sink_from_args,
)
from wsn_io.viz.spawn import check_port_free, free_port, spawn_viewer, url_host

__all__ = [
    "APP_ID",
    "BLUEPRINT_ROLES",
    "COLUMNAR_MIN_ROWS",
    "DEFAULT_BIND",
    "DEFAULT_CONNECT_URL",
    "DEFAULT_VIEWER_PORT",
    "ENTITY_PATHS",
    "MODES",
    "PACKET_DIRECTIONS",
    "PACKET_EVENTS",
    "ROBOT_ARROW_M",
    "ROLES",
    "SERVE_PORTS",
    "SUMMARY_PATH",
    "TIMELINES",
    "URL_SCHEMES",
    "Record",
    "RefusedRecord",
    "RerunArgError",
    "RerunSink",
    "RerunSpec",
    "Row",
    "add_rerun_arguments",
    "check_port_free",
    "default_blueprint",
    "free_port",
    "new_recording_id",
    "open_hint",
    "packet_row",
    "parse_rerun",
    "read_blueprint",
    "read_rrd",
    "recording_id_from_args",
    "rrd_stores",
    "sink_from_args",
    "spawn_viewer",
    "spec_from_args",
    "url_host",
]
