"""The built wheel carries the configs (and the data they name), so an
installed torchbundle runs ``python -m torchbundle`` from any folder."""
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_wheel_contains_every_config(tmp_path):
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                          "-w", str(tmp_path), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    (wheel,) = tmp_path.glob("torchbundle-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    conf = ROOT / "torchbundle" / "conf"
    wanted = sorted(p.relative_to(ROOT).as_posix() for p in conf.rglob("*") if p.suffix in (".yaml", ".csv"))
    assert len(wanted) > 40 and "torchbundle/conf/config.yaml" in wanted
    assert "torchbundle/conf/experiment/thesis/fig8_3_torsional.yaml" in wanted
    missing = [w for w in wanted if w not in names]
    assert not missing, f"not in the wheel: {missing}"
    assert "torchbundle/app/main.py" in names and "torchbundle/_version.py" in names
    entry = [n for n in names if n.endswith("entry_points.txt")]
    text = zipfile.ZipFile(wheel).read(entry[0]).decode()
    assert "torchbundle = torchbundle.app.main:main" in text
    assert "torchbundle-collect = torchbundle.app.collect:main" in text
