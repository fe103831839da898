"""Two habits of every command that writes a folder (docs/run-folder.md): one writer at a time
(:class:`RunLock`), and a refused command changes nothing on disk (:class:`FolderChanges`).
Used by ``pss train``, ``pss robot train`` and ``pss pretrain``."""

from __future__ import annotations

from pathlib import Path

from pss.errors import PSSError


class RunLock:
    """An exclusive ``fcntl`` lock on ``<run_dir>/.lock`` for this process's lifetime.

    A second process that tries to write the same run folder (a rerun started while an orphan of
    a killed sweep still trains there) is refused with one line. The lock dies with its process,
    however the process ends, so a killed run never leaves a stale lock.
    """

    def __init__(self, run_dir: str | Path) -> None:
        import fcntl

        self.path = Path(run_dir) / ".lock"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "a")  # never written: a refused command changes nothing
        try:
            fcntl.flock(self._f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._f.close()
            raise PSSError(
                f"run folder '{run_dir}' is in use by another process; wait for it to finish or "
                "stop it before rerunning"
            ) from None

    def release(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


class FolderChanges:
    """Undo what a refused command wrote to a run folder (docs/run-folder.md: a refused command
    changes nothing on disk).

    Taken before the first write: which entries the folder held and the bytes of its
    ``config.json``. If a :class:`~pss.errors.PSSError` ends the command before :meth:`commit`
    (a damaged checkpoint, replay or basis found on resume, a bad ``--k`` or basis for a new
    folder), every entry the command added is removed, ``config.json`` gets its old bytes back,
    and a folder the command created is removed whole.
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.existed = self.folder.exists()
        self.entries = {p.name for p in self.folder.iterdir()} if self.existed else set()
        cfg = self.folder / "config.json"
        self.config = cfg.read_bytes() if cfg.is_file() else None
        self.committed = False

    def commit(self) -> None:
        """The command has started its work: from here on nothing is undone."""
        self.committed = True

    def undo(self) -> None:
        import shutil

        if not self.existed:
            shutil.rmtree(self.folder, ignore_errors=True)
            return
        for p in self.folder.iterdir():
            if p.name not in self.entries:
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink(missing_ok=True)
        cfg = self.folder / "config.json"
        if self.config is not None and cfg.exists() and cfg.read_bytes() != self.config:
            cfg.write_bytes(self.config)

    def __enter__(self) -> FolderChanges:
        return self

    def __exit__(self, exc_type: type | None, exc: BaseException | None, tb: object) -> None:
        if exc_type is not None and issubclass(exc_type, PSSError) and not self.committed:
            self.undo()
