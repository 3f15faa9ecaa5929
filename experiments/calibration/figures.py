"""Compose one small PNG a thesis scenario for docs/: the CLI's side and end
renders (outputs/thesis/<name>/side.png, end.png), cropped to the bundle and
placed side by side, about 800 px wide, and a table of the runs' summaries
(results/scenarios.json).

Usage: python experiments/calibration/figures.py [name ...]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]
RUNS = ROOT / "outputs" / "thesis"
DOCS = ROOT / "docs"
WIDTH = 800


def crop(img: Image.Image, drop_right: float = 0.0, drop_bottom: float = 0.0, pad: int = 8) -> Image.Image:
    """Cut a render down to the bundle: leave out the colour bar's strip (the
    right part of the side view, the bottom of the end view), then the white
    margin."""
    a = np.asarray(img.convert("RGB")).astype(int)
    h, w = a.shape[:2]
    a = a[: h - int(drop_bottom * h), : w - int(drop_right * w)]
    ink = (a < 245).any(-1)
    rows, cols = np.nonzero(ink.any(1))[0], np.nonzero(ink.any(0))[0]
    if rows.size == 0:
        return img
    box = (max(cols[0] - pad, 0), max(rows[0] - pad, 0), min(cols[-1] + pad, a.shape[1]),
           min(rows[-1] + pad, a.shape[0]))
    return img.crop(box)


def compose(name: str) -> Path:
    side = crop(Image.open(RUNS / name / "side.png").convert("RGB"), drop_right=0.15)
    end = crop(Image.open(RUNS / name / "end.png").convert("RGB"), drop_bottom=0.11)
    h = 400
    side = side.resize((max(1, round(side.width * h / side.height)), h), Image.LANCZOS)
    end = end.resize((max(1, round(end.width * h / end.height)), h), Image.LANCZOS)
    out = Image.new("RGB", (side.width + end.width + 10, h), "white")
    out.paste(side, (0, 0))
    out.paste(end, (side.width + 10, 0))
    if out.width > WIDTH:
        out = out.resize((WIDTH, round(out.height * WIDTH / out.width)), Image.LANCZOS)
    DOCS.mkdir(exist_ok=True)
    path = DOCS / f"{name}.png"
    # An adaptive palette keeps a render's look at a third of the bytes.
    out.quantize(colors=192, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
    return path


def own_measures(npz_path: Path, summary: dict) -> dict:
    """``measures.summary`` (this folder's definitions) of a CLI run's nodes."""
    import torch
    from omegaconf import OmegaConf

    from torchbundle.app.cli import build_lattice

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import measures

    # summary.json's lattice: the instantiated node (_target_ and its arguments) plus the kind it made.
    lat_cfg = OmegaConf.create({"lattice": {k: v for k, v in summary["lattice"].items() if k != "kind"}})
    lattice = build_lattice(lat_cfg).to(torch.float64)
    x = torch.as_tensor(np.load(npz_path)["positions"], dtype=torch.float64)[None]
    row = measures.summary(x, lattice)[0]
    row["label"] = measures.label(row, lattice.kind)
    return row


def main(names):
    if not names:
        names = sorted(p.name for p in RUNS.iterdir() if (p / "summary.json").exists())
    table_path = Path(__file__).resolve().parent / "results" / "scenarios.json"
    table = json.loads(table_path.read_text()) if table_path.exists() else {}
    for name in names:
        summary = RUNS / name / "summary.json"
        if not summary.exists():
            print(f"{name}: no summary.json, skipped")
            continue
        s = json.loads(summary.read_text())
        table[name] = {k: s.get(k) for k in ("label", "alternating", "converged", "grad_rms", "iterations",
                                              "evaluations", "wall_time", "energy", "loads", "material", "lattice",
                                              "bc", "seed", "measures")}
        table[name]["calibration_measures"] = own_measures(RUNS / name / "result.npz", s)
        print(f"{name}: {compose(name)}")
    table_path.write_text(json.dumps(table, indent=1, sort_keys=True))


if __name__ == "__main__":
    main(sys.argv[1:])
