"""``python -m torchbundle`` / ``torchbundle``: the Hydra command line.

A thin ``@hydra.main`` around :func:`torchbundle.app.cli.run`. The configs
are packaged in ``torchbundle/conf`` (:data:`~torchbundle.app.cli.CONF_DIR`),
so an installed wheel carries them; outputs go under the working directory's
``outputs/`` (``multirun/`` for ``-m``).

Your own configs: put them in a folder and add it to Hydra's search path,
e.g. ``python -m torchbundle 'hydra.searchpath=[file:///abs/path/myconf]'
experiment=my_scene`` (``myconf/experiment/my_scene.yaml`` is then found
beside the packaged experiments; ``pkg://mypackage.conf`` names configs
inside an importable package).

Start-up checks (:func:`precheck`): before Hydra makes a run folder, the
config is composed with Hydra's compose API (every combination of a
``-m`` sweep) and validated (:func:`torchbundle.app.cli.validate`). A bad
value prints one or two lines naming the key and what is allowed, with no
traceback, and exits with status 2, leaving no folder behind. A write that
fails (a read-only folder, a full disk) prints one line naming the path and
the cause and exits with status 1, and so does a run into a folder that
another live run holds (:mod:`torchbundle.app.lock`). The default folder,
``outputs/<name>/<date>_<time>_<pid>``, is the run's own. A completed run that did not converge
exits 0: its status is in ``summary.json`` and its last log line is a
WARNING.

Ctrl-C (SIGINT) at any point after the imports, wherever it lands (the
pre-checks, Hydra's set-up, ``torch.optim``'s first import of
``torch._dynamo``, a solve, a write), ends in one line,
``torchbundle: interrupted (KeyboardInterrupt): ...``, and exit status 130
(128 + SIGINT, as a shell reports it), never a traceback. Once the run has
ended, by the interrupt or normally, a further Ctrl-C is ignored while the
interpreter exits (torch._dynamo's exit hook would otherwise print one).
"""
from __future__ import annotations

import atexit
import itertools
import logging
import os
import signal
import sys
from pathlib import Path

import hydra

from .. import _compat
from . import config as _config  # noqa: F401  (registers the schema in the ConfigStore)
from .cli import CONF_DIR, ConfigError, run
from .lock import FolderInUse

PROG = "torchbundle"
#: A sweep of at most this many scenes is checked scene by scene before it starts;
#: a larger one has each value of each swept key checked (with the other keys at
#: their first values), and every job still checks its own scene (what a scene's
#: check costs: docs/cli.md, "Sweeps").
MAX_PRECHECK = 64


#: The exit status of an interrupted run: 128 + SIGINT, as a shell reports a Ctrl-C.
INTERRUPTED = 128 + signal.SIGINT


class StartupError(Exception):
    """A config that cannot run, found before any folder is made (exit status 2)."""


def _fail(lines, status: int = 2):
    for i, line in enumerate(lines):
        print(f"{PROG}: error: {line}" if i == 0 else f"  {line}", file=sys.stderr)
    sys.exit(status)


def _options(group: str) -> list[str]:
    base = CONF_DIR / group
    return sorted(p.relative_to(base).with_suffix("").as_posix() for p in base.rglob("*.yaml"))


def _groups() -> list[str]:
    """The packaged config groups (``material`` was missing from a fixed list)."""
    return sorted(p.name for p in CONF_DIR.iterdir() if p.is_dir() and any(p.rglob("*.yaml")))


def _composition_message(exc: Exception, overrides: list[str]) -> list[str]:
    """One or two lines for a Hydra composition error: the key, the cause,
    the allowed values."""
    from hydra.errors import MissingConfigException

    text = str(exc)
    if isinstance(exc, MissingConfigException) or "Could not find" in text or "Could not load" in text:
        for group in _groups():
            for o in overrides:
                key, _, value = o.lstrip("+~").partition("=")
                if key == group and (f"'{group}/{value}'" in text or f"{group}/{value}" in text):
                    opts = _options(group)
                    return [f"{group}={value}: no such {group}",
                            f"available: {', '.join(opts)}"]
    cause = exc.__cause__ or exc
    full_key = getattr(cause, "full_key", None)
    first = str(cause).splitlines()[0] if str(cause) else text.splitlines()[0]
    if full_key:
        return [f"{full_key}: {first}"]
    return [line for line in text.splitlines() if line.strip()][:2]


def _expand(overrides: list[str], multirun: bool) -> list[list[str]]:
    """The override lists of every scene (the product of a sweep's values)."""
    if not multirun:
        return [overrides]
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides)
    axes = []
    for o in parsed:
        if o.is_sweep_override():
            if o.is_discrete_sweep() or o.is_range_sweep():
                vals = list(o.sweep_string_iterator())
            else:  # a glob: let Hydra expand it (each job is still checked by run)
                raise StartupError("skip")
            key = o.get_key_element()
            axes.append([f"{key}={v}" for v in vals])
        else:
            axes.append([o.input_line])
    total = 1
    for a in axes:
        total *= len(a)
    if total <= MAX_PRECHECK:
        return [list(c) for c in itertools.product(*axes)]
    first = [a[0] for a in axes]
    combos = [first]
    for i, a in enumerate(axes):
        for v in a[1:]:
            combos.append(first[:i] + [v] + first[i + 1:])
    return combos


def _run_dir(cfg) -> Path | None:
    """The single run's folder as Hydra will make it (None if it cannot be
    resolved before the run, e.g. it names the run's time)."""
    from omegaconf import OmegaConf

    raw = OmegaConf.select(cfg, "hydra.run.dir", throw_on_resolution_failure=False)
    if raw is None or "${now:" in str(OmegaConf.to_container(cfg.hydra.run, resolve=False).get("dir", "")):
        return None
    return Path(str(raw))


def precheck(argv: list[str]) -> int | None:
    """Compose and validate the run(s) of ``argv`` before Hydra starts.

    Returns None to go on with Hydra, or an exit status to stop with (0: a
    complete run in a read-only folder was skipped). A bad config exits 2.
    """
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig
    from hydra.core.utils import setup_globals

    parser = _compat.hydra_args_parser()
    if parser is None:
        return None  # no view of Hydra's command line (the warning says so): the run checks itself
    try:
        args = parser.parse_args(argv)
    except SystemExit:
        return None  # Hydra prints its own usage error
    if (args.help or args.hydra_help or args.cfg or args.info or args.shell_completion or args.config_path
            or args.config_dir or args.experimental_rerun or (args.config_name not in (None, "config"))):
        return None  # not a run, or configs we did not package: Hydra handles it
    overrides = list(args.overrides)
    try:
        combos = _expand(overrides, args.multirun)
    except StartupError:
        combos = [[o for o in overrides if "glob(" not in o]]
    except Exception as exc:  # a malformed override: Hydra's parser says why
        _fail([f"cannot parse the overrides: {str(exc).splitlines()[0]}"])
    setup_globals()
    GlobalHydra.instance().clear()
    try:
        return _check_all(args, combos)
    finally:  # leave no Hydra state behind for the real run (or the caller)
        HydraConfig.instance().cfg = None
        GlobalHydra.instance().clear()


def _check_all(args, combos) -> int | None:
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None, job_name="torchbundle"):
        for combo in combos:
            try:
                cfg = compose(config_name="config", overrides=combo, return_hydra_config=True)
            except Exception as exc:
                _fail(_composition_message(exc, combo))
            HydraConfig.instance().set_config(cfg)
            from omegaconf import OmegaConf

            task = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
            if args.multirun and task.get("outdir"):
                _fail(["outdir: a multirun puts each scene in its own folder under hydra.sweep.dir; "
                       "outdir would make every scene share one", "drop outdir=..., or give hydra.sweep.dir=..."])
            try:
                from .cli import validate

                validate(task)
            except ConfigError as exc:
                _fail([str(exc)])
            except Exception as exc:  # any other reason the scene cannot be built: still one line
                key = getattr(exc, "full_key", None)
                first = (str(exc).splitlines() or [type(exc).__name__])[0]
                _fail([f"{key}: {first}" if key else f"{type(exc).__name__}: {first}"])
            if not args.multirun:
                folder = _run_dir(cfg) if not task.get("outdir") else Path(task.outdir)
                status = _read_only_resume(task, folder)
                if status is not None:
                    return status
                _hold(folder)
    return None


def _hold(folder: Path | None) -> None:
    """Lock a single run's folder before Hydra writes its .hydra/ and log
    there, for the rest of the process (``run`` finds it held)."""
    from .lock import FolderInUse, acquire

    if folder is None:  # a folder named by the run's time and pid: no other run has it
        return
    try:
        acquire(folder)
    except FolderInUse as exc:
        _fail([str(exc)], 1)
    except OSError:
        return  # not writable: the run says so, naming the path


def _read_only_resume(task, folder: Path | None) -> int | None:
    """A run into an existing folder we cannot write: skip it if it holds the
    complete run (exit 0), else say so (exit 1). None: the folder is writable."""
    if folder is None or not folder.is_dir() or os.access(folder, os.W_OK):
        return None
    from .cli import _complete, _resume_mode, config_hash

    mode = _resume_mode(task)
    done = _complete(folder, task, config_hash(task), mode) if mode != "off" else None
    if done is not None:
        print(f"{PROG}: skipping {task.get('name', 'scene')}: a complete result is already in {folder} "
              f"(read-only; nothing written)")
        return 0
    _fail([f"{folder}: not writable (permission denied), and it holds no complete run of this config"], 1)
    return 1


class SafeFileHandler(logging.FileHandler):
    """The run's log file (``hydra.job_logging``'s file handler): where the
    file cannot be opened (a read-only or full folder), one warning on
    stderr and no file log, not a crash in Hydra's logging set-up."""

    def __init__(self, filename, mode="a", encoding=None, delay=False, errors=None):
        try:
            super().__init__(filename, mode, encoding, delay, errors)
        except OSError as exc:
            print(f"{PROG}: warning: no log file: cannot write {filename} ({exc.strerror or exc})", file=sys.stderr)
            logging.Handler.__init__(self)
            self.baseFilename = os.fspath(filename)
            self.mode, self.encoding, self.errors, self.stream = mode, encoding, errors, None
            self._dead = True

    def emit(self, record):
        if getattr(self, "_dead", False):
            return
        super().emit(record)


@hydra.main(config_path=str(CONF_DIR), config_name="config", version_base=None)
def _hydra_main(cfg):
    try:
        return run(cfg)
    except ConfigError as exc:
        _fail([str(exc)])
    except FolderInUse as exc:
        _fail([str(exc)], 1)
    except OSError as exc:
        where = exc.filename or "the output folder"  # the path the write was for
        _fail([f"cannot write {where}: {exc.strerror or exc}"], 1)


def _interrupted(exc: KeyboardInterrupt):
    """The one line and the exit status of a Ctrl-C (module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    best = getattr(exc, "result", None)  # a solver's best state so far rides on the exception (not saved)
    so_far = f"; the solve's best energy so far was {float(best.energy.max()):.8g} (not saved)" if best is not None else ""
    print(f"{PROG}: interrupted (KeyboardInterrupt){so_far}; a run folder without summary.json is incomplete, "
          f"and the same command redoes it", file=sys.stderr)
    sys.exit(INTERRUPTED)


def main():
    """The console script's entry point: :func:`precheck`, then Hydra; a
    Ctrl-C anywhere in them is :func:`_interrupted`."""
    try:
        status = precheck(sys.argv[1:])
        if status is not None:
            sys.exit(status)
        out = _hydra_main()
    except KeyboardInterrupt as exc:
        _interrupted(exc)
    # the run is over: nothing is left to interrupt in the exit hooks (the
    # last registered runs first, before torch._dynamo's)
    atexit.register(signal.signal, signal.SIGINT, signal.SIG_IGN)
    return out


if __name__ == "__main__":
    main()
