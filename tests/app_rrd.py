"""Helpers for the app tests: read an .rrd back with rerun's RrdReader, generate datasets."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from oidviz.app.launch import ServeProcess, free_port  # noqa: F401 - re-exported


def read_rrd(path) -> dict[str, dict[str, list]]:
    """``{entity_path: {column: [values...]}}`` of every data column (index columns skipped).

    Uses ``rerun.chunk.RrdReader(path).stream()`` (rerun-sdk 0.41); chunks of one entity are
    concatenated in file order.
    """
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        ent = str(chunk.entity_path)
        for name, field in zip(batch.schema.names, batch.schema, strict=True):
            meta = field.metadata or {}
            if meta.get(b"rerun:kind") != b"data":
                continue
            out[ent][name].extend(batch.column(name).to_pylist())
    return out


def settings_versions(rrd: dict, trial_id: str) -> dict[int, dict]:
    """Per analysis version of a trial: its row of ``trial/<id>/settings`` (decoded JSON)."""
    cols = rrd.get(f"/trial/{trial_id}/settings", {})

    def one(v):
        return v[0] if isinstance(v, list) and v else v

    found = {}
    for i, v in enumerate(cols.get("version", [])):
        if v is None:
            continue

        def at(name, i=i):
            return one(cols[name][i])

        found[int(one(v))] = {
            "crop": [at("crop_start"), at("crop_stop")],
            "status": at("status"),
            "Q_rel": json.loads(at("Q_rel_json")),
            "R_rel": json.loads(at("R_rel_json")),
            "K_hat": json.loads(at("K_hat_json")),
            "segment": json.loads(at("segment_json")),
        }
    return found


def generate(
    path: Path, trials: int = 2, seed: int = 1, tracking_noise: float = 1.0, dropouts: float = 2.0
) -> Path:
    """A small synthetic dataset with straight segments and no escapes (``oidviz generate``)."""
    subprocess.run(
        [
            sys.executable,
            "-m",
            "oidviz.cli",
            "generate",
            "--trials",
            str(trials),
            "--seed",
            str(seed),
            "--straight-fraction",
            "1",
            "--escape-fraction",
            "0",
            "--tracking-noise-scale",
            str(tracking_noise),
            "--dropout-rate",
            str(dropouts),
            "--out",
            str(path),
        ],
        check=True,
        capture_output=True,
    )
    return path


# ---------------------------------------------------------------------------------------------
# What a view of the blueprint shows, read from the .rrd (the viewer's own query rules)


def read_chunks(path, blueprint: bool = False) -> list[dict]:
    """Every chunk of the recording (or of the last blueprint store) in file order.

    Each is ``{"entity", "static", "index": {timeline: [values]}, "columns": {component:
    [row values]}, "row_ids": [bytes]}``.
    """
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    if not blueprint:
        return _chunks(reader.stream())
    # the blueprint sent last: the store whose newest row is the newest
    stores = [_chunks(reader.stream(store=s)) for s in reader.blueprints()]
    return max(stores, key=lambda chs: max((max(c["row_ids"]) for c in chs if c["row_ids"]),
                                           default=b""), default=[])  # fmt: skip


def _chunks(stream) -> list[dict]:
    out = []
    for chunk in stream:
        batch = chunk.to_record_batch()
        item = {"entity": str(chunk.entity_path), "static": chunk.is_static, "index": {},
                "columns": {}, "row_ids": []}  # fmt: skip
        for name, field in zip(batch.schema.names, batch.schema, strict=True):
            kind = (field.metadata or {}).get(b"rerun:kind")
            col = batch.column(name)
            if kind == b"data":
                item["columns"][name] = col.to_pylist()
            elif kind == b"index":
                item["index"][name] = col.cast("int64").to_pylist()
            elif kind == b"control":
                item["row_ids"] = col.to_pylist()
        out.append(item)
    return out


def rows(chunks: list[dict], entity: str, component: str) -> list:
    """Every row value of one component of one entity, in the order it was logged."""
    out = []
    for ch in chunks:
        if ch["entity"] == entity and component in ch["columns"]:
            out += zip(ch["row_ids"], ch["columns"][component], strict=True)
    return [v for _, v in sorted(out, key=lambda rv: rv[0])]


def read_blueprint(path) -> dict:
    """The blueprint in an .rrd/.rbl: latest value of every component (by ``blueprint`` time).

    Returns ``{"timeline", "root", "containers": {id: {...}}, "views": {id: {...}}}``; a
    container has ``kind`` (1 tabs, 2 horizontal, 3 vertical, 4 grid), ``contents`` (ids),
    ``name``, ``active_tab`` (id or None); a view has ``cls``, ``name``, ``origin``,
    ``query`` (its contents expressions).
    """
    latest: dict[tuple[str, str], tuple] = {}
    for ch in read_chunks(path, blueprint=True):
        times = ch["index"].get("blueprint") or [0] * len(ch["row_ids"])
        for comp, values in ch["columns"].items():
            for i, v in enumerate(values):
                if v is None:
                    continue
                key = (ch["entity"].lstrip("/"), comp)
                order = (times[i], ch["row_ids"][i] if ch["row_ids"] else b"")
                if key not in latest or order >= latest[key][0]:
                    latest[key] = (order, v)

    def get(entity, comp):
        hit = latest.get((entity, comp))
        return None if hit is None else hit[1]

    def first(v):
        return v[0] if isinstance(v, list) and v else v

    def ident(v):
        v = first(v) if not isinstance(v, str) else v
        return None if v is None else str(v).lstrip("/").split("/", 1)[-1]

    containers, views = {}, {}
    for entity, _comp in list(latest):
        kind, _, cid = entity.partition("/")
        if kind == "container" and cid not in containers:
            containers[cid] = {
                "kind": first(get(entity, "ContainerBlueprint:container_kind")),
                "contents": [ident(c) for c in get(entity, "ContainerBlueprint:contents") or []],
                "name": first(get(entity, "ContainerBlueprint:display_name")),
                "active_tab": ident(get(entity, "ContainerBlueprint:active_tab")),
            }
        elif kind == "view" and "/" not in cid and cid not in views:
            views[cid] = {
                "cls": first(get(entity, "ViewBlueprint:class_identifier")),
                "name": first(get(entity, "ViewBlueprint:display_name")),
                "origin": first(get(entity, "ViewBlueprint:space_origin")),
                "query": get(f"view/{cid}/ViewContents", "ViewContents:query") or [],
            }
    root = get("viewport", "ViewportBlueprint:root_container")
    root = first(root) if root and isinstance(root[0], list) else root
    import uuid

    root_id = str(uuid.UUID(bytes=bytes(root))) if root else None
    return {
        "timeline": first(get("time_panel", "TimePanelBlueprint:timeline")),
        "root": root_id,
        "containers": containers,
        "views": views,
    }


def blueprint_tabs(bp: dict) -> list[tuple[str, str]]:
    """``(name, id)`` of the root tab container's tabs, in order (a view's own name)."""
    root = bp["containers"][bp["root"]]
    out = []
    for cid in root["contents"]:
        item = bp["containers"].get(cid) or bp["views"].get(cid)
        out.append((item["name"], cid))
    return out


def active_tab(bp: dict) -> str:
    """Name of the root container's active tab (the first when none was set)."""
    tabs = blueprint_tabs(bp)
    want = bp["containers"][bp["root"]]["active_tab"]
    return next((name for name, cid in tabs if cid == want), tabs[0][0])


def tab_views(bp: dict, tab_id: str) -> list[dict]:
    """Every view inside a tab (depth first)."""
    if tab_id in bp["views"]:
        return [bp["views"][tab_id]]
    out = []
    for cid in bp["containers"][tab_id]["contents"]:
        out += tab_views(bp, cid)
    return out


def query_matches(query: list[str], origin: str, entity: str) -> bool:
    """rerun's view contents rules: ``+ path`` / ``- path`` lines, ``/**`` subtrees, ``$origin``."""
    inc = exc = False
    for line in query:
        line = line.strip()
        sign = "-" if line.startswith("-") else "+"
        expr = line.lstrip("+- ").replace("$origin", (origin or "/").rstrip("/") or "")
        expr = "/" + expr.strip("/") if expr not in ("", "/", "/**") else expr
        if expr.endswith("/**"):
            prefix = expr[: -len("/**")]
            hit = entity == prefix or entity.startswith(prefix.rstrip("/") + "/") or prefix == ""
        else:
            hit = entity == (expr or "/")
        if hit and sign == "+":
            inc = True
        elif hit:
            exc = True
    return inc and not exc


VIEW_COMPONENT = {
    "TimeSeries": "Scalars:scalars",
    "BarChart": "BarChart:values",
    "Tensor": "Tensor:data",
    "TextDocument": "TextDocument:text",
}


def _non_empty(v) -> bool:
    """A component row holds something to draw (an empty batch or tensor does not)."""
    if v is None:
        return False
    if isinstance(v, dict):  # tensor data: {shape, names, buffer}
        return bool(v.get("shape")) and int(np.prod(v["shape"])) > 0
    if isinstance(v, (list, tuple)):
        return any(_non_empty(x) for x in v)
    if isinstance(v, str):
        return v != ""
    return True


def _clears(chunks: list[dict]) -> dict[str, bytes]:
    """Row id of the newest static ``rr.Clear`` of each entity."""
    out: dict[str, bytes] = {}
    for ch in chunks:
        if ch["static"] and "Clear:is_recursive" in ch["columns"]:
            out[ch["entity"]] = max([out.get(ch["entity"], b""), *ch["row_ids"]])
    return out


def latest_static(chunks: list[dict], entity: str, component: str):
    """The value a latest-at view shows of a static component: None when there is none or a
    newer static ``rr.Clear`` hides it."""
    best, row = None, b""
    for ch in chunks:
        if ch["static"] and ch["entity"] == entity and component in ch["columns"]:
            for r, v in zip(ch["row_ids"], ch["columns"][component], strict=True):
                if r >= row:
                    best, row = v, r
    if best is None or _clears(chunks).get(entity, b"") > row:
        return None
    return best


def view_entities(chunks: list[dict], view: dict, timeline: str) -> dict[str, str]:
    """What ``view`` shows of each entity its query matches, on ``timeline``.

    ``"data"``: the entity has its view's component there (static, or temporal rows on the
    timeline); ``"retired"``: an empty static row shadows it, or a newer static ``Clear`` hides
    it (a recomputed series, or a result cleared until its stage runs); ``"no data on
    timeline"``: temporal rows only on other timelines; ``"static in a time series"``: rerun
    cannot plot it. Entities without the view's component are left out.
    """
    comp = VIEW_COMPONENT[view["cls"]]
    clears = _clears(chunks)
    per: dict[str, dict] = {}
    for ch in chunks:
        if comp not in ch["columns"] or not query_matches(
            view["query"], view["origin"], ch["entity"]
        ):
            continue
        e = per.setdefault(ch["entity"], {"static": None, "row": b"", "temporal": 0})
        values = ch["columns"][comp]
        if ch["static"]:
            for row, v in zip(ch["row_ids"], values, strict=True):
                if row >= e["row"]:  # the newest static row wins
                    e["static"], e["row"] = v, row
        elif timeline in ch["index"]:
            e["temporal"] += sum(_non_empty(v) for v in values)
    out = {}
    for ent, e in per.items():
        cleared = clears.get(ent, b"") > e["row"] and view["cls"] != "TimeSeries"
        if cleared or (e["static"] is not None and not _non_empty(e["static"])):
            out[ent] = "retired"
        elif e["static"] is not None:
            # a time series needs the time axis: rerun reports static scalars as an error
            out[ent] = "data" if view["cls"] != "TimeSeries" else "static in a time series"
        else:
            out[ent] = "data" if e["temporal"] else "no data on timeline"
    return out
