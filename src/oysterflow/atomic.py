"""Output files appear whole or not at all.

Every file oysterflow writes is written under a temporary name in its own
folder, then renamed into place (``os.replace``, atomic within one file
system): a killed job leaves no half-written output, so a run resumes
cleanly, and readers never see a partial file.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path, part: str = "") -> Iterator[Path]:
    """A temporary path beside ``path``, renamed onto it when the block ends
    without error and removed otherwise.

    The temporary name keeps the suffix (``.a.<pid><part>.tmp.png`` for
    ``a.png``), for writers that choose the format by it; ``part`` tells
    several temporary files of one process apart. The folder is created.

    Examples
    --------
    >>> import tempfile
    >>> folder = Path(tempfile.mkdtemp())
    >>> with atomic_path(folder / "a.txt") as tmp:
    ...     _ = tmp.write_text("whole")
    >>> (folder / "a.txt").read_text(), [p.name for p in folder.iterdir()]
    ('whole', ['a.txt'])
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path, os.getpid(), part)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def temporary_path(path, pid: int, part: str = "") -> Path:
    """The temporary path of :func:`atomic_path` in process ``pid``: to
    remove what a process killed in the block left behind."""
    path = Path(path)
    return path.with_name(f".{path.stem}.{pid}{part}.tmp{path.suffix}")
