"""Measured timings live in the benchmark and docs pages, where their machine,
date and load are written down; the library's docstrings and comments point
there (issue 23, item 10)."""
import re
from pathlib import Path

import torchbundle

PKG = Path(torchbundle.__file__).resolve().parent

NUMBER = r"\b\d+(?:\.\d+)?(?:-\d+(?:\.\d+)?)?\s?"
TIMING = re.compile(NUMBER + r"(?:µs|us|ms)\b"
                    + "|" + NUMBER + r"x\s(?:faster|slower|longer|the time)\b"
                    + "|" + NUMBER + r"(?:s|seconds|minutes?)\s(?:cold|warm|more|less|from|for|of|on|a|an|per|each)\b")


def _timings(text: str) -> list[str]:
    return [m.group(0) for m in TIMING.finditer(text)]


def test_the_pattern_finds_timings_and_leaves_the_rest():
    found = _timings("(603 us against 814 us), 1.3x faster, 0.67 ms, 13 s for the bundle, 0.1-0.3 s a scene, "
                     "80 µs an evaluation, 10 s more")
    assert len(found) == 8, found
    assert not _timings("scaled by ``1 + 0.25 s``, fitted ± 1 s.e., time_limit=1.5, 90% of the memory, 5x15")


def test_no_measured_timing_in_the_library_source():
    found = [f"{p.relative_to(PKG.parent)}:{i}: {t}" for p in sorted(PKG.rglob("*.py"))
             for i, line in enumerate(p.read_text().splitlines(), 1) for t in _timings(line)]
    assert not found, "move these to experiments/benchmarks/README.md or docs/, leaving a pointer:\n" + "\n".join(found)
