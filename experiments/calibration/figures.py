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


def _widest_run(mask: np.ndarray, gap: int = 40) -> tuple[int, int]:
    """The longest run of True in a 1-D mask, bridging gaps shorter than ``gap``."""
    idx = np.nonzero(mask)[0]
    if idx.size == 0:
        return 0, mask.size
    runs, start = [], idx[0]
    for a, b in zip(idx[:-1], idx[1:]):
        if b - a > gap:
            runs.append((start, a + 1))
            start = b
    runs.append((start, idx[-1] + 1))
    return max(runs, key=lambda r: r[1] - r[0])


def crop(img: Image.Image, pad: int = 8) -> Image.Image:
    """Cut a render down to the bundle: the widest block of non-white columns
    (which drops the side view's colour bar) and then of rows (the end view's)."""
    a = np.asarray(img.convert("RGB")).astype(int)
    ink = (a < 245).any(-1)
    c0, c1 = _widest_run(ink.any(0))
    r0, r1 = _widest_run(ink[:, c0:c1].any(1))
    box = (max(c0 - pad, 0), max(r0 - pad, 0), min(c1 + pad, a.shape[1]), min(r1 + pad, a.shape[0]))
    return img.crop(box)


def compose(name: str) -> Path:
    side = crop(Image.open(RUNS / name / "side.png").convert("RGB"))
    end = crop(Image.open(RUNS / name / "end.png").convert("RGB"))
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
    out.save(path, optimize=True)
    return path


def own_measures(npz_path: Path, summary: dict) -> dict:
    """``measures.summary`` (this folder's definitions) of a CLI run's nodes."""
    import torch
    from omegaconf import OmegaConf

    from torchbundle.cli import build_lattice

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import measures

    lat_cfg = OmegaConf.create({"lattice": summary["lattice"]})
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
