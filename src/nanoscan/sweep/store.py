"""The results directory of a sweep: one Parquet table, written so that a kill loses nothing.

``DIR/spec.json`` holds the canonical spec and its hash (a resumed sweep must match it).
Finished batches land as ``DIR/parts/points-<first>-<n>.parquet``, each written to a temporary
file and renamed (atomic on POSIX), so a part is either whole or absent. ``compact`` writes
``DIR/results.parquet`` (atomically) from the old table and every part, one row per point (the
first row of a point wins, so a part that a kill left behind after a compaction duplicates
nothing), then deletes the parts it took in. Readers always deduplicate the same way.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from nanoscan.errors import ConfigError
from nanoscan.formats import atomic_path, write_json_atomic
from nanoscan.robust.montecarlo import METRICS
from nanoscan.sweep.spec import Spec, changed_keys

RESULTS = "results.parquet"


def schema(spec: Spec) -> pa.Schema:
    """Return the table schema of ``spec``: point, parameters, metrics, error, time_s, spec_hash."""
    fields = [pa.field("point", pa.int64())]
    for name, p in spec.parameters.items():
        vals = p.get("values", [])
        fields.append(pa.field(name, pa.string() if any(isinstance(v, str) for v in vals) else pa.float64()))
    for m in METRICS:
        fields.append(pa.field(m, pa.bool_() if m in ("diverged", "loop_stable") else pa.float64()))
    fields += [pa.field("error", pa.string()), pa.field("time_s", pa.float64()), pa.field("spec_hash", pa.string())]
    return pa.schema(fields)


def check_dir(out, spec: Spec) -> Path:
    """Check, writing nothing, that ``out`` is new or holds a sweep of ``spec``; return it as a Path.

    Raises
    ------
    ConfigError
        If ``out`` holds a sweep of another spec (the message names the changed keys), or is a file.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out: {out} exists and is not a directory")
    meta = out / "spec.json"
    if meta.exists():
        try:
            old = json.loads(meta.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--out: {meta} is not a sweep's spec.json ({exc})") from None
        if old.get("hash") != spec.hash:
            keys = changed_keys(old.get("spec", {}), spec.doc)
            raise ConfigError(f"--out: {out} holds a sweep of another spec (changed: {', '.join(keys) or 'hash'}); "
                              "use a new --out or the old spec")
    return out


def open_dir(out, spec: Spec) -> Path:
    """Create ``out`` for ``spec`` (``spec.json``, ``parts/``) after :func:`check_dir`; return it."""
    out = check_dir(out, spec)
    (out / "parts").mkdir(parents=True, exist_ok=True)
    if not (out / "spec.json").exists():
        write_json_atomic(out / "spec.json", {"hash": spec.hash, "spec": spec.doc})
    return out


def write_part(out: Path, rows: list, sch: pa.Schema) -> Path:
    """Write one finished batch of rows as a part file, atomically; return its path."""
    first = min(r["point"] for r in rows)
    path = Path(out) / "parts" / f"points-{first:09d}-{len(rows)}.parquet"
    table = pa.Table.from_pylist(rows, schema=sch)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)
    return path


def _parts(out: Path) -> list:
    return sorted(p for p in (Path(out) / "parts").glob("points-*.parquet"))


def _dedup(table: pa.Table) -> pa.Table:
    """One row per point (the first), sorted by point."""
    if table.num_rows == 0:
        return table
    idx = pa.array(range(table.num_rows))
    first = table.append_column("_i", idx).group_by("point").aggregate([("_i", "min")])["_i_min"]
    kept = table.take(first)
    return kept.take(pc.sort_indices(kept["point"]))


def read_table(out, sch: pa.Schema | None = None) -> pa.Table:
    """Return the results so far: the compacted table and every part, one row per point."""
    out = Path(out)
    tables = []
    if not out.is_dir():
        return (sch or pa.schema([pa.field("point", pa.int64())])).empty_table()
    if (out / RESULTS).exists():
        tables.append(pq.read_table(out / RESULTS))
    tables += [pq.read_table(p) for p in _parts(out)]
    if not tables:
        return (sch or pa.schema([pa.field("point", pa.int64())])).empty_table()
    if sch is not None:
        tables = [t.select(sch.names).cast(sch) for t in tables]
    return _dedup(pa.concat_tables(tables))


def done_points(out) -> set:
    """Return the set of point numbers already in ``out``."""
    return set(read_table(out)["point"].to_pylist())


def compact(out, sch: pa.Schema) -> pa.Table:
    """Fold every part into ``results.parquet`` (atomically), delete those parts; return the table."""
    out = Path(out)
    parts = _parts(out)
    table = read_table(out, sch)
    with atomic_path(out / RESULTS) as tmp:
        pq.write_table(table, tmp)
    for p in parts:
        os.remove(p)
    return table
