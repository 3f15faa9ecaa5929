"""Gather a sweep's ``summary.json`` files into one CSV table.

``python -m torchbundle.app.collect DIR [-o table.csv]`` (or ``torchbundle-collect``)
walks ``DIR`` for ``summary.json`` files (one a scene), flattens each record
(nested keys joined with dots: ``loads.nx``, ``energies.bending``) and writes
one row a scene, columns in first-seen order, to ``DIR/summary.csv`` by default.
Each row carries the scene's ``status`` (converged, not_converged, saddle) and
``stable`` where its summary has them. A bad folder exits 2, a write that
fails (read-only folder, full disk) exits 1, each with one line naming the
path and the cause.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from ..io import atomic_write


def flatten(d: dict, prefix: str = "") -> dict:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``; lists become JSON text."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, (list, tuple)):
            out[key] = json.dumps(v)
        else:
            out[key] = v
    return out


def collect(root, output=None) -> tuple[Path, list[dict]]:
    """Write the table of every ``summary.json`` under ``root``; returns its
    path and the rows (each with ``path``: the scene's folder relative to ``root``)."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"root: {root} is not a directory")
    files = sorted(root.rglob("summary.json"))
    if not files:
        raise ValueError(f"root: no summary.json under {root} (has the sweep run yet?)")
    rows, columns = [], ["path"]
    for f in files:
        try:
            rec = json.loads(f.read_text())
        except ValueError as exc:
            raise ValueError(f"{f} is not valid JSON ({exc})") from None
        row = {"path": str(f.parent.relative_to(root)) or "."}
        row.update(flatten(rec))
        for k in row:
            if k not in columns:
                columns.append(k)
        rows.append(row)
    output = root / "summary.csv" if output is None else Path(output)
    with atomic_write(output, "w") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, restval="")
        w.writeheader()
        w.writerows(rows)
    return output, rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="torchbundle-collect", description=__doc__.split("\n\n")[0])
    p.add_argument("root", help="a sweep's directory (e.g. multirun/<name>/<date>)")
    p.add_argument("-o", "--output", help="CSV file to write (default ROOT/summary.csv)")
    args = p.parse_args(argv)
    try:
        out, rows = collect(args.root, args.output)
    except ValueError as exc:
        print(f"torchbundle-collect: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a read-only folder, a full disk: one line naming the path and the cause
        where = args.output or Path(args.root) / "summary.csv"
        print(f"torchbundle-collect: cannot write {where}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    print(f"{len(rows)} scenes -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
