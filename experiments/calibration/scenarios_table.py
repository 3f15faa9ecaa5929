"""The README's scenario table from the runs of run_scenarios.sh (outputs/thesis/<name>/summary.json).

    python experiments/calibration/scenarios_table.py
"""
from __future__ import annotations

import json
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[2]


def main():
    lines = ["| scene | label | ring senses | status | λ_min | gradient RMS | iterations | solve s |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for f in sorted((ROOT / "outputs" / "thesis").glob("*/summary.json")):
        s = json.loads(f.read_text())
        lab = s["label"] + (" (rings alternate)" if s.get("alternating") else "")
        lam = s.get("min_eigenvalue")
        rings = "".join("+" if h > 0 else "-" if h < 0 else "0" for h in s["measures"].get("ring_handedness", []))
        lines.append(f"| {f.parent.name} | {lab} | {rings} | {s['status']} | "
                     f"{'' if lam is None else f'{lam:.1e}'} | {s['grad_rms']:.1e} | {s['iterations']} | "
                     f"{s['wall_time']:.1f} |")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
