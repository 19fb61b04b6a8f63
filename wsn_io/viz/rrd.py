"""Reading .rrd files back with Rerun's own ``rerun.chunk.RrdReader``: the entities with their
rows, times and values (:func:`read_rrd`), the stores (:func:`rrd_stores`), the blueprint's
views (:func:`read_blueprint`), and the command that opens the files (:func:`open_hint`).
"""

from __future__ import annotations

import os
import shlex
import shutil
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NamedTuple

from wsn_io.viz.blueprint import TIMELINES


class Row(NamedTuple):
    """One temporal row of an entity: its time on each timeline and its component values."""

    times: dict[str, int]
    values: dict[str, Any]


def _column_values(arr: Any) -> list[Any]:
    import pyarrow as pa

    if pa.types.is_timestamp(arr.type) or pa.types.is_duration(arr.type):
        arr = arr.cast(pa.int64())
    return arr.to_pylist()


def _unwrap(v: Any) -> Any:
    """A component batch of one instance as the instance itself."""
    if isinstance(v, list) and len(v) == 1:
        return v[0]
    return v


def _read_store(
    reader: Any, store: Any, out: dict[str, dict], rows: dict[str, list[Row]]
) -> None:
    for chunk in reader.stream(store=store):
        rb = chunk.to_record_batch()
        entity = chunk.entity_path.lstrip("/")
        timelines: list[str] = []
        comps: list[str] = []
        for f in rb.schema:
            kind = (f.metadata or {}).get(b"rerun:kind", b"").decode()
            if kind == "index":
                timelines.append(f.name)
            elif kind == "data":
                comps.append(f.name)
        e = out.setdefault(
            entity, {"rows": {}, "static_rows": 0, "times": {}, "values": {}, "static": {}}
        )
        cols = {name: _column_values(rb.column(name)) for name in timelines + comps}
        if chunk.is_static:
            e["static_rows"] += rb.num_rows
            for c in comps:
                for v in cols[c]:
                    if v is not None:
                        e["static"][c] = _unwrap(v)
            continue
        for tl in timelines:
            e["rows"][tl] = e["rows"].get(tl, 0) + rb.num_rows
        for i in range(rb.num_rows):
            rows.setdefault(entity, []).append(
                Row(
                    times={tl: cols[tl][i] for tl in timelines},
                    values={c: None if cols[c][i] is None else _unwrap(cols[c][i]) for c in comps},
                )
            )


def read_rrd(paths: Iterable[str | Path] | str | Path) -> dict[str, dict]:
    """Read .rrd files back (their recordings, merged) with ``rerun.chunk.RrdReader``.

    Returns, per entity path (no leading slash, e.g. ``"world/true"``)::

        {"rows": {timeline: number of temporal rows on it},
         "n": number of temporal rows,
         "times": {timeline: [time of each row]},   # wall in UNIX ns, sequences as ints
         "values": {component: [value of each row]},  # e.g. "Points2D:positions": [[x, y]..]
         "static_rows": number of static rows, "static": {component: last static value}}

    Temporal rows are sorted by (wall, sample, slot); ``values`` are aligned with them (None
    where a row lacks the component); a batch of one instance is unwrapped (a Scalars row is a
    float, a Points2D row of one point is [x, y]). Positions are float32 in the file.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    from rerun.chunk import RrdReader

    out: dict[str, dict] = {}
    rows: dict[str, list[Row]] = {}
    for p in paths:
        reader = RrdReader(Path(p))
        for store in reader.recordings():
            _read_store(reader, store, out, rows)
    for entity, e in out.items():
        rs = rows.get(entity, [])
        rs.sort(key=lambda r: tuple(r.times.get(tl, -(2**62)) for tl in TIMELINES))
        tls = sorted({tl for r in rs for tl in r.times})
        comps = sorted({c for r in rs for c in r.values})
        e["n"] = len(rs)
        e["times"] = {tl: [r.times.get(tl) for r in rs] for tl in tls}
        e["values"] = {c: [r.values.get(c) for r in rs] for c in comps}
    return out


def rrd_stores(paths: Iterable[str | Path] | str | Path) -> list[dict[str, str]]:
    """The stores in .rrd files: ``{"path", "kind", "application_id", "recording_id"}``."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    from rerun.chunk import RrdReader

    res = []
    for p in paths:
        reader = RrdReader(Path(p))
        for s in [*reader.recordings(), *reader.blueprints()]:
            res.append(
                {
                    "path": str(p),
                    "kind": s.kind,
                    "application_id": s.application_id,
                    "recording_id": s.recording_id,
                }
            )
    return res


def read_blueprint(paths: Iterable[str | Path] | str | Path) -> list[dict[str, Any]]:
    """The views of the blueprints stored in .rrd files: ``{"class", "origin", "name"}``
    (class ``"2D"``, ``"TimeSeries"``, ``"TextLog"`` ...)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    from rerun.chunk import RrdReader

    views = []
    for p in paths:
        reader = RrdReader(Path(p))
        for store in reader.blueprints():
            out: dict[str, dict] = {}
            rows: dict[str, list[Row]] = {}
            _read_store(reader, store, out, rows)
            for entity, rs in rows.items():
                if not entity.startswith("view/") or entity.count("/") != 1:
                    continue
                v: dict[str, Any] = {}
                for r in rs:
                    v.update({c: x for c, x in r.values.items() if x is not None})
                views.append(
                    {
                        "class": v.get("ViewBlueprint:class_identifier"),
                        "origin": v.get("ViewBlueprint:space_origin"),
                        "name": v.get("ViewBlueprint:display_name"),
                    }
                )
    return views


def open_hint(paths: Iterable[str | Path] | str | Path) -> str:
    """The command that opens .rrd files (or viewer URLs) in one viewer, merged, e.g.
    ``rerun run/sensor.rrd run/base.rrd`` (``.venv/bin/rerun`` when not on PATH)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    exe = "rerun"
    venv_exe = Path(sys.executable).with_name("rerun")
    on_path = shutil.which("rerun")
    if venv_exe.exists() and (on_path is None or Path(on_path).resolve() != venv_exe.resolve()):
        try:
            exe = os.path.relpath(venv_exe)
            if exe.startswith(".."):
                exe = str(venv_exe)
        except ValueError:
            exe = str(venv_exe)
    return " ".join([shlex.quote(exe), *(shlex.quote(str(p)) for p in paths)])
