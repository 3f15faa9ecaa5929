"""Results on disk: ``result.npz`` and atomic writes.

A result file holds the state ``q`` (…, 2, F, n), the node positions
(…, F, n+1, 3), the per-term energies, the solver's outcome, the run's
config as YAML text and the library version that wrote it. Every write goes
to a temporary file in the same directory and is then renamed with
``os.replace``, so a crash never leaves a half-written file under the final
name.
"""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

#: Layout version of ``result.npz``; bump it when the layout changes.
FORMAT_VERSION = 1
_ENERGY_PREFIX = "energy__"
_REQUIRED = ("format_version", "library_version", "q", "positions", "config_yaml", "energy_names")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _make_readable(tmp) -> None:
    # mkstemp creates 0600 files; give the result the permissions of a plain open().
    os.chmod(tmp, 0o666 & ~_umask())


def _library_version() -> str:
    from ._version import __version__

    return __version__


def _version_tuple(v: str) -> tuple:
    parts = []
    for p in str(v).split("+")[0].split("."):
        digits = "".join(ch for ch in p if ch.isdigit())
        parts.append(int(digits) if digits else 0)
        if not p.isdigit():
            break
    return tuple(parts)


@contextlib.contextmanager
def atomic_path(path) -> Iterator[Path]:
    """A temporary path next to ``path`` (same suffix) for writers that take a
    file name (PyVista); it is renamed to ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        _make_readable(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def is_temporary(path) -> bool:
    """True for the name of a temporary file of :func:`atomic_path`
    (``.<stem>.<random>.tmp<suffix>``) or folder of ``render.write_vtm``
    (``.<stem>.<random>.tmpdir``)."""
    name = Path(path).name
    return name.startswith(".") and (".tmp" in name[1:]) and name.count(".") >= 3


def remove_stale_temporaries(folder) -> list[Path]:
    """Remove the temporary files and folders (:func:`is_temporary`) that a
    killed writer left in ``folder`` (not below it); returns what was removed.
    Call it only where no other writer is at work in ``folder``."""
    import shutil

    folder = Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for p in folder.iterdir():
        if not is_temporary(p):
            continue
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
        except FileNotFoundError:
            pass
    return removed


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb") -> Iterator[Any]:
    """Open a temporary file next to ``path``; on success it replaces ``path``.

    On an exception the temporary file is removed and ``path`` is untouched.
    The temporary name keeps ``path``'s suffix (writers that go by it work).
    """
    with atomic_path(path) as tmp:
        with open(tmp, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def write_json(path, data: dict) -> Path:
    """Write ``data`` as indented JSON, atomically."""
    text = json.dumps(data, indent=2, sort_keys=False, default=_json_default) + "\n"
    with atomic_write(path, "w") as f:
        f.write(text)
    return Path(path)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    try:
        import torch

        if isinstance(o, torch.Tensor):
            return o.detach().cpu().tolist()
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _np(v) -> np.ndarray:
    if hasattr(v, "detach"):
        v = v.detach().cpu().numpy()
    return np.asarray(v)


@dataclass
class LoadedResult:
    """A result read back by :func:`load_result`.

    ``q`` (…, 2, F, n) and ``positions`` (…, F, n+1, 3) are numpy arrays in
    the dtype they were solved in; ``energies`` maps term names to arrays of
    the batch shape; ``config`` is the run's config (an OmegaConf
    ``DictConfig``) and ``config_yaml`` its text.
    """

    q: np.ndarray
    positions: np.ndarray
    energies: dict
    energy: np.ndarray
    grad_rms: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    evaluations: int
    wall_time: float
    message: str
    method: str
    config_yaml: str
    library_version: str
    format_version: int
    path: Path | None = None
    extra: dict = field(default_factory=dict)

    @property
    def config(self):
        from omegaconf import OmegaConf

        return OmegaConf.create(self.config_yaml)

    def __repr__(self) -> str:
        return (f"LoadedResult(path={str(self.path)!r}, q={self.q.shape}, energy={self.energy}, "
                f"converged={self.converged}, library_version={self.library_version!r})")


def save_result(path, *, q, positions, energies: dict, config_yaml: str, energy=None, grad_rms=None,
                converged=None, iterations=None, evaluations: int = 0, wall_time: float = 0.0, message: str = "",
                method: str = "", extra: dict | None = None) -> Path:
    """Write ``result.npz`` atomically (uncompressed, so it round-trips bit for bit).

    Args:
        q: (…, 2, F, n) angles; positions: (…, F, n+1, 3) nodes.
        energies: term name -> energy of batch shape (…).
        config_yaml: the run's config as YAML text.
        energy, grad_rms, converged, iterations, evaluations, wall_time,
            message, method: the solver's outcome (:class:`~torchbundle.Result`).
        extra: further arrays, stored under ``extra__<name>``.
    """
    if not isinstance(config_yaml, str):
        raise TypeError(f"config_yaml must be YAML text (str), got {type(config_yaml).__name__}")
    names = list(energies)
    for nm in names:
        if not isinstance(nm, str) or not nm:
            raise ValueError(f"energies: names must be non-empty strings, got {nm!r}")
    arrays = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "library_version": np.array(_library_version()),
        "q": _np(q),
        "positions": _np(positions),
        "config_yaml": np.array(config_yaml),
        "energy_names": np.array(names, dtype=str) if names else np.zeros(0, dtype="<U1"),
        "energy": _np(np.nan if energy is None else energy),
        "grad_rms": _np(np.nan if grad_rms is None else grad_rms),
        "converged": _np(False if converged is None else converged).astype(bool),
        "iterations": _np(0 if iterations is None else iterations).astype(np.int64),
        "evaluations": np.array(int(evaluations), dtype=np.int64),
        "wall_time": np.array(float(wall_time)),
        "message": np.array(str(message)),
        "method": np.array(str(method)),
    }
    for nm in names:
        arrays[_ENERGY_PREFIX + nm] = _np(energies[nm])
    for k, v in (extra or {}).items():
        arrays["extra__" + k] = _np(v)
    for k, v in arrays.items():
        if v.dtype == object:
            raise TypeError(f"{k}: cannot store an object array in result.npz")
    with atomic_write(path, "wb") as f:
        np.savez(f, **arrays)
    return Path(path)


def save_solve(path, model, result, config_yaml: str, extra: dict | None = None) -> Path:
    """:func:`save_result` of a :class:`~torchbundle.Result` of ``model``."""
    import torch

    with torch.no_grad():
        x = model.positions(result.q)
    return save_result(path, q=result.q, positions=x, energies=result.energies, config_yaml=config_yaml,
                       energy=result.energy, grad_rms=result.grad_rms, converged=result.converged,
                       iterations=result.iterations, evaluations=result.evaluations, wall_time=result.wall_time,
                       message=result.message, method=result.method, extra=extra)


def load_result(path) -> LoadedResult:
    """Read a ``result.npz`` written by :func:`save_result` (exactly: same
    arrays, dtypes and config text).

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is truncated, corrupt or not a torchbundle result,
            or it was written by a newer torchbundle than this one.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"path: no result file at {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise ValueError(
            f"path: {path} is truncated or corrupt and cannot be read ({type(exc).__name__}: {exc}). "
            f"The run that wrote it probably crashed or the copy is incomplete; rerun the scene "
            f"(a complete run also has summary.json) or copy the file again.") from None
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise ValueError(f"path: {path} is not a torchbundle result file (missing {missing}); "
                         f"it may be truncated, or written by another program")
    fmt = int(data["format_version"])
    written_by = str(data["library_version"])
    here = _library_version()
    if fmt > FORMAT_VERSION or _version_tuple(written_by) > _version_tuple(here):
        raise ValueError(
            f"path: {path} was written by torchbundle {written_by} (result format {fmt}), which is newer "
            f"than this torchbundle {here} (reads formats up to {FORMAT_VERSION}). "
            f"Upgrade torchbundle (git pull && pip install -e .) to read it.")
    names = [str(n) for n in data["energy_names"]]
    energies = {}
    for nm in names:
        key = _ENERGY_PREFIX + nm
        if key not in data:
            raise ValueError(f"path: {path} lists energy {nm!r} but has no array for it; the file is damaged")
        energies[nm] = data[key]
    extra = {k[len("extra__"):]: v for k, v in data.items() if k.startswith("extra__")}
    return LoadedResult(
        q=data["q"], positions=data["positions"], energies=energies, energy=data["energy"],
        grad_rms=data["grad_rms"], converged=data["converged"], iterations=data["iterations"],
        evaluations=int(data["evaluations"]), wall_time=float(data["wall_time"]), message=str(data["message"]),
        method=str(data["method"]), config_yaml=str(data["config_yaml"]), library_version=written_by,
        format_version=fmt, path=path, extra=extra)


__all__ = ["FORMAT_VERSION", "LoadedResult", "atomic_path", "atomic_write", "load_result", "save_result",
           "save_solve", "write_json"]
