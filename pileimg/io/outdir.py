"""Output directories that never lose earlier results: checked before the work, locked, staged.

A command writes its outputs into a staging directory ``DIR/.pileimg/stage``; they replace
the directory's old outputs only when the run succeeds (:func:`staged_output`). Meanwhile an
exclusive lock (``DIR/.pileimg/lock``, :func:`fcntl.flock`) keeps a second run out. A manifest
(``DIR/.pileimg/manifest.json``) names the command and the outputs of the run the directory
holds, so that a rerun of the same command removes its own stale outputs (and nothing else),
and a run of another command is refused unless forced.

An interrupted run leaves its checkpoint in the stage; the next run continues it with
``resume=True``, discards it with ``fresh=True``, and is refused otherwise (it would delete it).
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from pileimg.errors import InputError, PileimgError
from pileimg.io.runlog import capture_run_log
from pileimg.io.tables import meta_path

__all__ = [
    "COMMAND_OUTPUTS",
    "Stage",
    "DirLock",
    "check_out_dir",
    "check_out_file",
    "existing_command",
    "staged_output",
    "clean_stale_temps",
    "stage_dir",
    "check_resumable",
]

log = logging.getLogger(__name__)

_META = ".pileimg"
_STAGE = "stage"
_MANIFEST = "manifest.json"
_STAGE_INFO = "stage.json"
_LOCK = "lock"

def _with_sidecars(*patterns: str) -> tuple[str, ...]:
    """*patterns* and, after each CSV's, that of its metadata sidecar (:func:`pileimg.io.tables.meta_path`)."""
    out: list[str] = []
    for pat in patterns:
        out.append(pat)
        if pat.endswith(".csv"):
            out.append(meta_path(pat).name)
    return tuple(out)


#: What each command writes at the top of its directory (glob patterns), for directories
#: written before manifests existed and for recognising another command's leftovers.
COMMAND_OUTPUTS: dict[str, tuple[str, ...]] = {
    "profiles": _with_sidecars("surface.csv", "profiles.csv", "frames.csv", "frame.png", "run.json", ".partial"),
    "analyze": _with_sidecars("surface.csv", "profiles.csv", "frames.csv", "frame.png", "run.json", ".partial",
                              "alignment.csv", "profiles_aligned.csv", "deviation.csv", "fit.json", "fit_dry.json",
                              "fit_wet.json", "residuals.csv"),
    "simulate": _with_sidecars("profiles.csv", "profiles.parquet", "kinks.csv", "counters.csv", "lattice_*.npz",
                               "fit.json", "fit_wet.json", "residuals.csv", "deviation.csv", "checkpoints", "run.json"),
    "compare": _with_sidecars("compare.csv", "compare_deviation.csv", "compare_budget.csv", "fit_*.json", "run.json"),
    "bench": _with_sidecars("bench_*.csv", "bench_*.png", "run.json"),
    "demo": ("experiment", "simulation", "compare", "bench", "report.html", "run.json"),
}

# Checkpoints a stage may hold (profiles: .partial/state.csv; simulate: checkpoints/*.npz).
_CHECKPOINT_GLOBS = (".partial/state.csv", "*/.partial/state.csv", "checkpoints/*.npz")
# Checkpoints of a finished run kept among the outputs, which --resume starts from.
_RESUMABLE_OUTPUTS = ("checkpoints",)


def check_resumable(saved: Any, current: dict[str, Any], source: Any, where: Any) -> None:
    """Refuse to resume from a checkpoint whose input file changed (size, time or content of its head).

    Parameters
    ----------
    saved : dict
        The checkpoint's fingerprint (not a dict: not a checkpoint of this program).
    current : dict
        The fingerprint of the input now. Both hold ``input_file``
        (:func:`pileimg.io.files.input_fingerprint`); the other keys are compared by the caller.
    source : object
        The input, named in messages.
    where : object
        The checkpoint, named in messages.

    Raises
    ------
    InputError
        The input changed, or the checkpoint predates fingerprints of the input's content.
    """
    if not isinstance(saved, dict):
        raise InputError(f"{where}: not a checkpoint of this program (no fingerprint); run with --fresh to start again")
    if saved.get("input_file") != current.get("input_file"):
        what = "a checkpoint without a record of the input's content" if "input_file" not in saved else \
            "the checkpoint of an earlier version of it: it changed since (size, time or content)"
        raise InputError(f"{source}: {where} holds {what}; resuming would mix old and new frames, "
                         "run with --fresh (or without --resume) to start again")


def stage_dir(directory: str | os.PathLike[str]) -> Path:
    """Where a run into *directory* stages its outputs (and an interrupted run keeps its checkpoint).

    Parameters
    ----------
    directory : str or os.PathLike
        The output directory.

    Returns
    -------
    pathlib.Path
        ``DIR/.pileimg/stage``.
    """
    return Path(directory) / _META / _STAGE


def _reason(exc: OSError) -> str:
    if exc.errno == errno.EROFS:
        return "read-only file system"
    text = exc.strerror or type(exc).__name__
    return text[0].lower() + text[1:]


def _probe(directory: Path, option: str, shown: Path) -> None:
    """Create and delete a file in *directory*: the cheapest proof that outputs can be written."""
    try:
        fd, name = tempfile.mkstemp(prefix=".pileimg-probe-", dir=directory)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise InputError(f"cannot write {option} {shown}: {_reason(exc)}") from exc


def _make_dir(directory: Path, option: str, shown: Path) -> None:
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except FileExistsError as exc:
        raise InputError(f"cannot write {option} {shown}: a part of the path is a file") from exc
    except OSError as exc:
        raise InputError(f"cannot write {option} {shown}: {_reason(exc)}") from exc
    _probe(directory, option, shown)


def check_out_dir(path: str | os.PathLike[str], *, option: str = "--out") -> Path:
    """Make sure *path* is (or can be made) a writable directory; create it.

    Parameters
    ----------
    path : str or os.PathLike
        The output directory.
    option : str
        The option name used in messages.

    Returns
    -------
    pathlib.Path
        *path*.

    Raises
    ------
    InputError
        ``cannot write --out X: <reason>`` (a file, a read-only file system, no permission, ...).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"cannot write {option} {p}: exists and is not a directory")
    _make_dir(p, option, p)
    return p


def check_out_file(path: str | os.PathLike[str], *, option: str = "--out") -> Path:
    """Make sure the file *path* can be written (atomically, beside itself); create its parent.

    Parameters
    ----------
    path : str or os.PathLike
        The output file.
    option : str
        The option name used in messages.

    Returns
    -------
    pathlib.Path
        *path*.

    Raises
    ------
    InputError
        ``cannot write --json X: is a directory`` and the like.
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(f"cannot write {option} {p}: is a directory")
    if p.exists() and not p.is_file():
        raise InputError(f"cannot write {option} {p}: not a regular file")
    parent = p.parent
    if parent.exists() and not parent.is_dir():
        raise InputError(f"cannot write {option} {p}: {parent} is not a directory")
    _make_dir(parent, option, p)
    return p


def clean_stale_temps(directory: str | os.PathLike[str], *, depth: int = 1) -> list[Path]:
    """Remove the temporaries of atomic writes that a killed process left (see :mod:`pileimg.io.atomic`).

    Only files whose writer process is gone are removed.

    Parameters
    ----------
    directory : str or os.PathLike
        The directory searched.
    depth : int
        Levels of sub-directories searched below the directory's own files.

    Returns
    -------
    list of pathlib.Path
        The removed files.
    """
    from pileimg.io.atomic import is_stale_temp

    d = Path(directory)
    removed = []
    patterns = [".*.tmp"] + [("*/" * k) + ".*.tmp" for k in range(1, depth + 1)]
    for pattern in patterns:
        for tmp in d.glob(pattern):
            if _META in tmp.parts[len(d.parts):] or not is_stale_temp(tmp):
                continue
            with contextlib.suppress(OSError):
                tmp.unlink()
                removed.append(tmp)
    if removed:
        log.info("removed %d temporary file(s) left by an interrupted write in %s", len(removed), d)
    return removed


class DirLock:
    """An exclusive, non-blocking lock on a directory (released when the process ends, even by kill -9).

    Use it as a context manager, or call :meth:`acquire` and :meth:`release`.

    Parameters
    ----------
    directory : str or os.PathLike
        The directory to lock (the lock file lives in its ``.pileimg`` folder).

    Raises
    ------
    InputError
        ``DIR is in use by pid N`` when another process holds it.
    """

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        self._fh: IO[str] | None = None

    def acquire(self) -> DirLock:
        """Take the lock.

        Returns
        -------
        DirLock
            This lock, held.

        Raises
        ------
        InputError
            Another process holds it.
        """
        import fcntl

        meta = self.directory / _META
        meta.mkdir(exist_ok=True)
        fh = open(meta / _LOCK, "a+", encoding="utf-8")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            fh.seek(0)
            holder = fh.read().strip() or "unknown"
            fh.close()
            raise InputError(f"{self.directory} is in use by pid {holder} (another pileimg run); "
                             "wait for it to finish or choose another --out") from exc
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        self._fh = fh
        return self

    def release(self) -> None:
        """Release the lock (nothing happens if it is not held)."""
        if self._fh is not None:
            import fcntl

            with contextlib.suppress(OSError):
                self._fh.seek(0)
                self._fh.truncate()
            fcntl.flock(self._fh.fileno(), fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None

    def __enter__(self) -> DirLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def existing_command(directory: str | os.PathLike[str]) -> str | None:
    """The command whose run *directory* holds (from its manifest, else its ``run.json``), or None.

    Parameters
    ----------
    directory : str or os.PathLike
        The output directory.

    Returns
    -------
    str or None
        The command (``"profiles"``, ``"simulate"``, ...); None for a directory without a run.
    """
    d = Path(directory)
    manifest = _read_json(d / _META / _MANIFEST)
    if manifest is not None and isinstance(manifest.get("command"), str):
        return str(manifest["command"])
    run = _read_json(d / "run.json")
    if run is not None and isinstance(run.get("command"), str):
        return str(run["command"])
    return None


def _matching(directory: Path, patterns: tuple[str, ...]) -> set[str]:
    return {p.name for p in directory.iterdir() if any(fnmatch.fnmatchcase(p.name, pat) for pat in patterns)}


def _has_checkpoint(stage: Path) -> bool:
    return any(any(stage.glob(g)) for g in _CHECKPOINT_GLOBS)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


@dataclass
class Stage:
    """A run's staging directory (write outputs into ``path``) and the directory it replaces.

    Attributes
    ----------
    path : Path
        Where the run writes (``DIR/.pileimg/stage``).
    target : Path
        The output directory ``DIR``.
    command : str
        The command writing it.
    keep : set of str
        Old outputs to keep although this run did not rewrite them (e.g. the sub-directory of a
        batch input that failed this time).
    """

    path: Path
    target: Path
    command: str
    keep: set[str] = field(default_factory=set)

    def shown(self, path: str | os.PathLike[str]) -> Path:
        """Where a path inside the stage will be once the run is committed.

        Parameters
        ----------
        path : str or os.PathLike
            A path inside ``Stage.path`` (others are returned as they are).

        Returns
        -------
        pathlib.Path
            The same path inside ``Stage.target``.
        """
        p = Path(path)
        try:
            return self.target / p.relative_to(self.path)
        except ValueError:
            return p


def _commit(stage: Stage, *, replace_other: str | None) -> list[str]:
    """Move the staged outputs into place; remove stale outputs of this (or the replaced) command."""
    target, meta = stage.target, stage.target / _META
    new = sorted(p.name for p in stage.path.iterdir())
    manifest = _read_json(meta / _MANIFEST)
    old: set[str] = set()
    for command in {stage.command, *([replace_other] if replace_other else [])}:
        if manifest is not None and manifest.get("command") == command and isinstance(manifest.get("outputs"), list):
            old |= {str(n) for n in manifest["outputs"] if isinstance(n, str) and "/" not in n and n not in ("", ".", "..")}
        elif command in COMMAND_OUTPUTS:
            old |= _matching(target, COMMAND_OUTPUTS[command])
    old.discard(_META)
    kept = {n for n in stage.keep if (target / n).exists()}
    trash = meta / "trash"
    _remove(trash)
    trash.mkdir()
    # no run.json while the directory is in between two runs
    if (target / "run.json").exists():
        os.replace(target / "run.json", trash / "run.json")
    with contextlib.suppress(FileNotFoundError):
        (meta / _MANIFEST).unlink()
    for name in sorted(old - set(new) - kept):
        if (target / name).exists() or (target / name).is_symlink():
            os.replace(target / name, trash / name)
            log.info("removed stale output %s of an earlier %s run", target / name, stage.command)
    for name in (n for n in new if n != "run.json"):
        dst = target / name
        if dst.exists() or dst.is_symlink():
            os.replace(dst, trash / name)
        os.replace(stage.path / name, dst)
    if "run.json" in new:
        os.replace(stage.path / "run.json", target / "run.json")
    outputs = sorted(set(new) | kept)
    from pileimg.io.atomic import write_json_atomic

    write_json_atomic(meta / _MANIFEST, {"command": stage.command, "outputs": outputs})
    _remove(trash)
    others = []
    for command, patterns in COMMAND_OUTPUTS.items():
        if command != stage.command:
            leftovers = sorted(_matching(target, patterns) - set(outputs) - set(COMMAND_OUTPUTS.get(stage.command, ())))
            if leftovers:
                others.append(f"{', '.join(leftovers)} (like a '{command}' run's)")
    if others:
        log.warning("%s also holds %s, not written by this run: left as they are", target, "; ".join(others))
    return outputs


@contextlib.contextmanager
def staged_output(
    path: str | os.PathLike[str],
    *,
    command: str,
    force: bool = False,
    resume: bool = False,
    fresh: bool = False,
    option: str = "--out",
    resumable: bool = True,
) -> Iterator[Stage]:
    """Check, lock and stage the output directory *path* of one run of *command*.

    Yields a :class:`Stage`; the run writes into ``stage.path``. On success the staged outputs
    replace the old ones (the run's own stale outputs are removed, unrelated files kept); on an
    error the old outputs are untouched and the stage is removed, except for the checkpoint of
    a run that was interrupted, or that a resumed run was refused or failed with. The run's log
    (what ``-v`` shows) is written to ``run.log`` among its outputs
    (:func:`pileimg.io.runlog.capture_run_log`).

    Parameters
    ----------
    path : path
        The output directory (created).
    command : str
        The command writing it (``"profiles"``, ``"simulate"``, ...).
    force : bool
        Replace the run of another command that the directory holds (refused otherwise).
    resume : bool
        Keep and continue the checkpoint of an interrupted run (and of a finished run's
        ``checkpoints/``).
    fresh : bool
        Discard such a checkpoint (without ``resume`` or ``fresh`` the run is refused).
    option : str
        The option name used in messages.
    resumable : bool
        False for a command that cannot continue a checkpoint (``demo``): its stage is never
        kept, and one that an interrupted run left is discarded.

    Yields
    ------
    Stage
        The staging directory: write the run's outputs into ``stage.path``.

    Raises
    ------
    InputError
        The directory cannot be written, is in use, holds another command's run, or holds a
        checkpoint that neither ``resume`` nor ``fresh`` says what to do with.
    """
    target = Path(path)
    created = not target.exists()
    check_out_dir(target, option=option)
    lock = DirLock(target).acquire()
    stage = Stage(path=target / _META / _STAGE, target=target, command=command)
    info_path = target / _META / _STAGE_INFO
    keep_stage = False
    copied = False  # the stage's checkpoints are copies of a finished run's (the originals stay in DIR)
    owns_stage = False  # refused before taking the stage over: leave it (an interrupted run's checkpoint) alone
    try:
        clean_stale_temps(target, depth=1)
        other = existing_command(target)
        if other is not None and other != command and not force:
            raise InputError(f"{option} {target} holds a '{other}' run; choose another directory or add --force to replace it")
        if stage.path.exists():
            info = _read_json(info_path) or {}
            staged_by = str(info.get("command", "unknown"))
            if resume and staged_by not in (command, "unknown"):
                raise InputError(f"{target}: the checkpoint there is of an interrupted '{staged_by}' run, not '{command}'; "
                                 "use --fresh to discard it")
            if not resume:
                if _has_checkpoint(stage.path) and not fresh and resumable:
                    raise InputError(f"{target} holds the checkpoint of an interrupted '{staged_by}' run: add --resume "
                                     "to continue it or --fresh to discard it")
                shutil.rmtree(stage.path)
        owns_stage = True
        if not stage.path.exists():
            stage.path.mkdir(parents=True)
            if resume and (other is None or other == command):
                for name in _RESUMABLE_OUTPUTS:
                    if (target / name).is_dir():
                        shutil.copytree(target / name, stage.path / name)
                        copied = True
        from pileimg.io.atomic import write_json_atomic

        write_json_atomic(info_path, {"command": command, "pid": os.getpid()})
        clean_stale_temps(stage.path, depth=2)
        try:
            with capture_run_log(stage.path):  # run.log: what -v shows, kept with the outputs
                yield stage
        except PileimgError:
            # refused or failed: a fresh stage goes; a resumed one keeps its checkpoint (a refusal must not lose
            # it), unless that is a copy of the finished run's, which would then pass for an interrupted run's
            keep_stage = resumable and resume and not copied and _has_checkpoint(stage.path)
            raise
        except BaseException:
            keep_stage = resumable and _has_checkpoint(stage.path)  # interrupted: --resume continues from here
            raise
        _commit(stage, replace_other=other if (other is not None and other != command) else None)
    finally:
        if owns_stage and not keep_stage:
            _remove(stage.path)
            with contextlib.suppress(FileNotFoundError):
                info_path.unlink()
        if created and owns_stage and not keep_stage and not any(p.name != _META for p in target.iterdir()):
            lock.release()
            shutil.rmtree(target, ignore_errors=True)  # we made it and nothing came of it
        else:
            lock.release()
