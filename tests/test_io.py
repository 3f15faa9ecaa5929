"""result.npz round trips, damaged and newer files, atomic writes (torchbundle/io.py)."""
import json
import os
import zipfile

import numpy as np
import pytest
import torch

import torchbundle as tb
from torchbundle import io as tbio

CONFIG_YAML = "lattice:\n  kind: axisymmetric\n  n: 4\nloads:\n  nx: 0.25\nname: \"it's: a test\"\n"


def _solved(dtype=torch.float64, batch=None):
    lat = tb.AxisymmetricLattice(2, 4, 4, 2.0)
    nx = 0.01 if batch is None else torch.linspace(0.0, 0.02, batch)
    model = tb.Model(lat, [tb.Bending(1.0, 10.0), tb.Springs(0.01), tb.AxialLoad(nx)],
                     boundary=[tb.Pinned(100.0)], dtype=dtype)
    q0 = model.initial_state(0 if batch is None else list(range(batch))).to(dtype)
    res = tb.minimize(model, q0, gtol=1e-3, max_iter=50)
    return model, res


@pytest.mark.parametrize("dtype,batch", [(torch.float64, None), (torch.float32, None), (torch.float64, 3)])
def test_round_trip_is_exact(tmp_path, dtype, batch):
    model, res = _solved(dtype, batch)
    path = tbio.save_solve(tmp_path / "result.npz", model, res, CONFIG_YAML, extra={"tag": np.arange(3)})
    back = tb.load_result(path)
    x = model.positions(res.q)
    assert back.q.dtype == res.q.numpy().dtype and np.array_equal(back.q, res.q.numpy())
    assert back.positions.shape == tuple(x.shape) and np.array_equal(back.positions, x.detach().numpy())
    assert list(back.energies) == list(res.energies)
    for k, v in res.energies.items():
        assert np.array_equal(back.energies[k], v.numpy())
    assert np.array_equal(back.energy, res.energy.numpy())
    assert np.array_equal(back.converged, res.converged.numpy())
    assert np.array_equal(back.iterations, res.iterations.numpy())
    assert back.evaluations == res.evaluations and back.wall_time == res.wall_time
    assert back.message == res.message and back.method == res.method
    assert back.config_yaml == CONFIG_YAML
    assert back.config.loads.nx == 0.25 and back.config.name == "it's: a test"
    assert back.library_version == tb.__version__ and back.format_version == tbio.FORMAT_VERSION
    assert np.array_equal(back.extra["tag"], np.arange(3))


def test_truncated_file_says_what_to_do(tmp_path):
    model, res = _solved()
    path = tbio.save_solve(tmp_path / "result.npz", model, res, CONFIG_YAML)
    data = path.read_bytes()
    for cut in (len(data) // 2, 100, 0):
        bad = tmp_path / f"cut{cut}.npz"
        bad.write_bytes(data[:cut])
        with pytest.raises(ValueError, match="truncated or corrupt.*rerun the scene"):
            tb.load_result(bad)


def test_newer_version_is_refused(tmp_path, monkeypatch):
    model, res = _solved()
    monkeypatch.setattr(tbio, "_library_version", lambda: "99.1.0")
    path = tbio.save_solve(tmp_path / "new.npz", model, res, CONFIG_YAML)
    monkeypatch.undo()
    with pytest.raises(ValueError, match=r"written by torchbundle 99\.1\.0.*newer than this torchbundle.*Upgrade"):
        tb.load_result(path)
    monkeypatch.setattr(tbio, "FORMAT_VERSION", tbio.FORMAT_VERSION + 1)
    path2 = tbio.save_solve(tmp_path / "fmt.npz", model, res, CONFIG_YAML)
    monkeypatch.undo()
    with pytest.raises(ValueError, match=f"result format {tbio.FORMAT_VERSION + 1}.*newer"):
        tb.load_result(path2)


def test_older_library_version_reads(tmp_path, monkeypatch):
    model, res = _solved()
    monkeypatch.setattr(tbio, "_library_version", lambda: "0.0.9")
    path = tbio.save_solve(tmp_path / "old.npz", model, res, CONFIG_YAML)
    monkeypatch.undo()
    assert tb.load_result(path).library_version == "0.0.9"


def test_not_a_result_and_missing_file(tmp_path):
    other = tmp_path / "other.npz"
    np.savez(other, a=np.arange(3))
    with pytest.raises(ValueError, match="not a torchbundle result file"):
        tb.load_result(other)
    with pytest.raises(FileNotFoundError, match="no result file"):
        tb.load_result(tmp_path / "nope.npz")


def test_save_result_rejects_bad_input(tmp_path):
    with pytest.raises(TypeError, match="config_yaml"):
        tbio.save_result(tmp_path / "r.npz", q=np.zeros((2, 1, 2)), positions=np.zeros((1, 3, 3)),
                         energies={}, config_yaml={"a": 1})
    with pytest.raises(ValueError, match="energies"):
        tbio.save_result(tmp_path / "r.npz", q=np.zeros((2, 1, 2)), positions=np.zeros((1, 3, 3)),
                         energies={"": 1.0}, config_yaml="")
    assert not list(tmp_path.iterdir())


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "summary.json"
    tbio.write_json(target, {"a": 1})
    with pytest.raises(RuntimeError):
        with tbio.atomic_write(target, "w") as f:
            f.write('{"half": ')
            raise RuntimeError("crash mid-write")
    assert json.loads(target.read_text()) == {"a": 1}  # the old file is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]  # no temp file left
    mask = os.umask(0)
    os.umask(mask)
    assert (target.stat().st_mode & 0o777) == (0o666 & ~mask)


def test_npz_is_a_plain_zip(tmp_path):
    # ParaView-free readers (numpy alone) open it: no pickles inside.
    model, res = _solved()
    path = tbio.save_solve(tmp_path / "result.npz", model, res, CONFIG_YAML)
    with zipfile.ZipFile(path) as z:
        assert "q.npy" in z.namelist()
    with np.load(path, allow_pickle=False) as z:
        assert str(z["config_yaml"]) == CONFIG_YAML


# -- every malformed file is one error type (ResultFileError) naming the path and the cause ---------
def _arrays(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _rewrite(path, arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _drop(key):
    return lambda a: {k: v for k, v in a.items() if k != key}


def _set(key, value):
    return lambda a: {**a, key: value}


MALFORMED = {
    "no energy": (_drop("energy"), r"missing \['energy'\]"),
    "no q": (_drop("q"), r"missing \['q'\]"),
    "no method": (_drop("method"), r"missing \['method'\]"),
    "no energy array": (_drop("energy__bending"), r"lists 'bending' but there is no array 'energy__bending'"),
    "q 2-D": (lambda a: {**a, "q": a["q"][0]}, r"q must be a floating array of shape \(\.\.\., 2, F, n\)"),
    "q integer": (lambda a: {**a, "q": a["q"].astype(np.int64)}, "q must be a floating array"),
    "q complex": (lambda a: {**a, "q": a["q"].astype(np.complex128)}, "q must be a floating array"),
    "positions shape": (lambda a: {**a, "positions": a["positions"][..., :2]}, "positions must be a floating array"),
    "energy of a batch": (lambda a: {**a, "energy": np.zeros(3)}, r"energy must have shape \(\) or \(\)"),
    "energy text": (_set("energy", np.array("12.5")), "energy must be a float array"),
    "term energy shape": (lambda a: {**a, "energy__bending": np.zeros(4)}, "energy__bending must be a floating"),
    "converged float": (_set("converged", np.array(1.0)), "converged must be a bool array"),
    "evaluations array": (_set("evaluations", np.arange(2)), r"evaluations must have shape \(\)"),
    "format_version text": (_set("format_version", np.array("1")), "format_version must be a int scalar"),
    "energy_names numbers": (_set("energy_names", np.arange(2)), "energy_names must be a 1-D array of strings"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_result_files_raise_one_error_naming_path_and_cause(tmp_path, case):
    model, res = _solved()
    good = tbio.save_solve(tmp_path / "result.npz", model, res, CONFIG_YAML)
    change, cause = MALFORMED[case]
    bad = tmp_path / "bad.npz"
    _rewrite(bad, change(_arrays(good)))
    with pytest.raises(tb.ResultFileError, match=cause) as err:
        tb.load_result(bad)
    assert str(bad) in str(err.value) and err.value.path == bad
    assert isinstance(err.value, ValueError)  # old `except ValueError` callers still catch it


def test_files_that_are_not_a_result_zip_raise_the_same_error(tmp_path):
    model, res = _solved()
    data = tbio.save_solve(tmp_path / "result.npz", model, res, CONFIG_YAML).read_bytes()
    cases = {
        "text.npz": b"just some text, not a zip at all\n",
        "empty.npz": b"",
        "half.npz": data[: len(data) // 2],
        "tail.npz": data[len(data) // 2:],
        "flipped.npz": data[:400] + bytes(b ^ 0xFF for b in data[400:800]) + data[800:],
    }
    for name, blob in cases.items():
        (tmp_path / name).write_bytes(blob)
    np.save(tmp_path / "bare.npy", np.arange(3.0))
    (tmp_path / "dir.npz").mkdir()
    for name in (*cases, "bare.npy", "dir.npz"):
        with pytest.raises(tb.ResultFileError, match=f"path: {tmp_path / name}: ") as err:
            tb.load_result(tmp_path / name)
        assert err.value.cause, name


class _Payload:
    """Unpickling this creates ``marker``: the proof that a loader ran pickled code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.mark.parametrize("where", ["extra__payload", "message"])
def test_a_pickled_payload_is_refused_and_never_unpickled(tmp_path, where):
    """A result file with an object array (a pickle) inside: load_result
    refuses it without running it. This fails if load_result ever switches
    to allow_pickle=True: the marker file appears and the load succeeds."""
    model, res = _solved()
    good = tbio.save_solve(tmp_path / "result.npz", model, res, CONFIG_YAML)
    marker = tmp_path / "pwned"
    arrays = _arrays(good)
    payload = np.empty((), dtype=object)
    payload[()] = _Payload(marker)
    arrays[where] = payload
    bad = tmp_path / "pickled.npz"
    _rewrite(bad, arrays)
    with np.load(bad, allow_pickle=True) as z:  # the payload is live: a pickling loader runs it
        z[where]
    assert marker.exists()
    marker.unlink()
    with pytest.raises(tb.ResultFileError, match="pickled object array, which is never unpickled"):
        tb.load_result(bad)
    assert not marker.exists()
