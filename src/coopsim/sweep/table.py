"""The results table of a sweep: ``results.csv``, one row per run, written as runs finish.

Each row is appended and flushed as its run finishes, so a killed sweep keeps every
finished run (a half-written last line is dropped when the table is read back). When a
row brings a column the header lacks (a metric that only some runs have), the file is
rewritten once with the wider header. At the end the file is rewritten sorted by run
index, and ``results.parquet`` is written beside it when pyarrow is installed.

Columns, in order: ``index``; one per swept key (its value as the YAML text of the
``--set``); ``status`` (completed | diverged | error), ``cause``, ``t_end``,
``theorem``, ``tau_star``; per metric ``<name>_final``, ``<name>_iae`` (the time
integral of |e| by the trapezoid rule) and ``<name>_t_tol`` (time to tolerance, empty
if never); in dynamic mode ``torque_saturated`` and ``speed_saturated`` (fraction of
steps at the limit, mean over robots and wheels); ``wall_s``; ``sets`` (JSON list of
every ``--set`` string that reproduces the row with ``coopsim run``). Floats are
written by repr, so they read back exactly.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

HEAD = ["index"]
MIDDLE_HEAD = ["status", "cause", "t_end", "theorem", "tau_star"]
TAIL = ["wall_s", "sets"]
TEXT = {"status", "cause", "theorem", "sets"}


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | tuple):
        return json.dumps(list(value))
    return str(value)


def _decode(col: str, text: str, keys: set[str]):
    if col in TEXT or col in keys:
        return json.loads(text) if col == "sets" and text else text
    if text == "":
        return None
    if col == "index":
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def order_columns(columns: list[str], keys: list[str]) -> list[str]:
    fixed = HEAD + keys + MIDDLE_HEAD
    middle = [c for c in columns if c not in fixed and c not in TAIL]
    return fixed + middle + TAIL


class ResultsTable:
    """``results.csv`` of a sweep whose swept keys are ``keys``."""

    def __init__(self, path: Path, keys: list[str]):
        self.path = Path(path)
        self.keys = list(keys)
        self.columns = order_columns([], self.keys)
        self._file = None

    def exists(self) -> bool:
        return self.path.is_file() and self.path.stat().st_size > 0

    def read(self) -> list[dict]:
        """The rows on disk, decoded (numbers as floats, swept values as their text)."""
        if not self.exists():
            return []
        with self.path.open(newline="") as f:  # as csv wants: a cell's own \r is kept
            text = f.read()
        if not text.endswith("\n"):  # killed while writing a line: drop the partial row
            text = text[: text.rfind("\n") + 1]
        reader = csv.DictReader(io.StringIO(text))
        keys = set(self.keys)
        rows = []
        for raw in reader:
            if None in raw or any(v is None for v in raw.values()):
                continue  # a malformed (truncated) line
            rows.append({c: _decode(c, v, keys) for c, v in raw.items()})
        if reader.fieldnames:
            self.columns = order_columns(list(reader.fieldnames), self.keys)
        return rows

    def open(self, rows: list[dict]) -> None:
        """Start appending after ``rows`` (those already read, or none for a new table)."""
        self._rewrite(rows)
        self._file = self.path.open("a", newline="")

    def append(self, row: dict) -> None:
        new = [c for c in row if c not in self.columns]
        if new:
            rows = self.read()
            self.columns = order_columns(self.columns + new, self.keys)
            self.close()
            self._rewrite(rows)
            self._file = self.path.open("a", newline="")
        csv.writer(self._file).writerow([_cell(row.get(c)) for c in self.columns])
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def finish(self) -> list[dict]:
        """Rewrite sorted by index; write Parquet if pyarrow is there. Returns the rows."""
        self.close()
        rows = sorted(self.read(), key=lambda r: r["index"])
        self._rewrite(rows)
        write_parquet(rows, self.columns, self.keys, self.path.with_suffix(".parquet"))
        return rows

    def _rewrite(self, rows: list[dict]) -> None:
        for row in rows:
            for c in row:
                if c not in self.columns:
                    self.columns = order_columns([*self.columns, c], self.keys)
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(self.columns)
            for row in rows:
                w.writerow([_cell(row.get(c)) for c in self.columns])
        os.replace(tmp, self.path)


def _typed_key_column(texts: list) -> list:
    """Swept values as numbers where every one is a number, else as their YAML text."""
    import yaml

    parsed = {t: yaml.safe_load(t) for t in set(texts) if t}  # each distinct text once
    values = [parsed[t] if t else None for t in texts]
    numeric = all(
        v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in values
    )
    return [None if v is None else float(v) for v in values] if numeric else texts


def write_parquet(rows: list[dict], columns: list[str], keys: list[str], path: Path) -> bool:
    """``results.parquet`` (numbers typed, swept values numeric where they are numbers)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    data = {}
    for c in columns:
        col = [r.get(c) for r in rows]
        if c in keys:
            col = _typed_key_column(col)
        elif c == "sets":
            col = [json.dumps(v) if v is not None else None for v in col]
        elif c not in TEXT and c != "index":
            col = [None if v is None or v == "" else float(v) for v in col]
        data[c] = col
    pq.write_table(pa.table(data), path)
    return True
