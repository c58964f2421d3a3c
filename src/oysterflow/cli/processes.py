"""Processes a command forks: batches computed side by side in worker
processes (:class:`Workers`), and a GeoParquet file written by a process of
its own (:class:`WriterProcess`).

Both fork from the command's process as it is, which must then run no other
thread (a lock another thread holds at the fork stays held in the child).
Their children ignore Ctrl-C (which reaches every process of the command)
and end when their pipes close, also when the command dies.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from oysterflow.errors import OysterflowError

# The command's ends of its children's pipes. A child forked later closes
# them: a child's pipe then closes when the command dies, not when the last
# of its siblings does.
_PARENT_ENDS: set[int] = set()


def _fork(child_ends, parent_ends) -> int:
    """Fork this process; returns the child's pid, and 0 in the child.

    This process closes ``child_ends`` and keeps ``parent_ends`` (file
    descriptors); the child closes those and the ends kept for the children
    forked before it, and ignores Ctrl-C. Ctrl-C is held back meanwhile: one
    before the child ignores it would stop the child, and one before this
    process knows the child would orphan it.
    """
    import signal

    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        pid = os.fork()
        if pid == 0:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            for fd in {*parent_ends, *_PARENT_ENDS}:
                os.close(fd)
            _PARENT_ENDS.clear()
            return 0
        for fd in child_ends:
            os.close(fd)
        _PARENT_ENDS.update(parent_ends)
        return pid
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _close(pipe) -> None:
    """Close one of this process's ends of a child's pipe (a file object)."""
    _PARENT_ENDS.discard(pipe.fileno())
    with contextlib.suppress(BrokenPipeError):  # bytes unflushed for a child that died
        pipe.close()


def _error_message(exc) -> str:
    """An exception as one line: an OysterflowError's or an OSError's own
    message (as the command gives it), anything else with its type and the
    line that raised it."""
    import traceback

    if isinstance(exc, (OysterflowError, OSError)):
        return str(exc)
    where = traceback.extract_tb(exc.__traceback__)[-1]
    return (f"{type(exc).__name__}: {exc} ({Path(where.filename).name}, line {where.lineno}, "
            f"in {where.name})")


class WorkerError(OysterflowError):
    """``fn`` raised in a worker process of :class:`Workers`, or the process
    died, on the item at ``index``."""

    def __init__(self, index, message):
        super().__init__(message)
        self.index = index


class Workers:
    """``fn(item)`` for each of ``items``, computed in ``processes`` worker
    processes forked from this one, iterated in the order of ``items``.

    The workers are forked on entry, from this process as it is: they
    inherit ``fn`` and ``items``, so only the items' indices and ``fn``'s
    results (pickled) pass through their pipes. This process must have no
    other thread then (a lock another thread holds at the fork stays held in
    the child). Each worker is handed the next item as soon as it sends back
    a result, so a worker slowed by other load takes fewer. A worker ignores
    Ctrl-C (which reaches every process of the command), and ends when its
    pipe closes, also when this process dies. On leaving the block, for any
    reason, the workers still computing are ended, and all are reaped.

    Raises
    ------
    WorkerError
        When ``fn`` raises in a worker (the message gives its type, message
        and the line that raised, or an OysterflowError's or OSError's
        message alone), or a worker dies (its exit status).

    Examples
    --------
    >>> with Workers(abs, [-1, 2, -3], 2) as results:
    ...     list(results)
    [1, 2, 3]
    """

    def __init__(self, fn, items, processes: int):
        self.fn, self.items, self.processes = fn, items, processes
        self.pids, self.tasks, self.results = [], [], []  # per worker
        self.busy = {}  # worker -> index of the item it computes
        self.next = 0

    def __enter__(self):
        try:
            for _ in range(self.processes):
                task_out, task_in = os.pipe()
                result_out, result_in = os.pipe()
                pid = _fork((task_out, result_in), (task_in, result_out))
                if pid == 0:
                    self._serve(task_out, result_in)
                self.pids.append(pid)
                self.tasks.append(open(task_in, "wb", buffering=0))
                self.results.append(open(result_out, "rb"))
            for worker in range(self.processes):
                self._hand(worker)
        except BaseException:
            self.close()
            raise
        return self

    def _serve(self, tasks, results):
        """A worker's life: compute the items whose indices come through
        ``tasks`` (4 bytes each), send ``(True, result)`` or ``(False,
        message)`` through ``results``, and end the process when ``tasks``
        closes."""
        import gc
        import pickle

        code = 1
        try:
            # the collector need not walk the objects inherited (each page it
            # touched would be copied)
            gc.freeze()
            with open(results, "wb") as out:
                while len(task := os.read(tasks, 4)) == 4:
                    try:
                        reply = (True, self.fn(self.items[int.from_bytes(task, "little")]))
                    except Exception as exc:
                        reply = (False, _error_message(exc))
                    pickle.dump(reply, out, protocol=pickle.HIGHEST_PROTOCOL)
                    out.flush()
            code = 0
        finally:
            os._exit(code)

    def _hand(self, worker):
        if self.next < len(self.items):
            self.busy[worker], self.next = self.next, self.next + 1
            try:
                self.tasks[worker].write(self.busy[worker].to_bytes(4, "little"))
            except BrokenPipeError:
                raise self._died(worker) from None

    def __iter__(self):
        import pickle
        import select

        done = {}
        for index in range(len(self.items)):
            while index not in done:
                ready, _, _ = select.select([self.results[w] for w in self.busy], [], [])
                for pipe in ready:
                    worker = self.results.index(pipe)
                    try:
                        ok, value = pickle.load(pipe)
                    except (EOFError, OSError, pickle.UnpicklingError):
                        raise self._died(worker) from None
                    item = self.busy.pop(worker)
                    if not ok:
                        raise WorkerError(item, f"{value}, in a worker process")
                    self._hand(worker)
                    done[item] = value
            yield done.pop(index)

    def _died(self, worker):
        """The error of a worker found dead, reaped, on the item it had."""
        return WorkerError(self.busy.pop(worker), f"its worker process died (exit status "
                                                  f"{self._reap(worker)})")

    def _reap(self, worker):
        """Wait for a worker's end; returns its exit status (negative: the signal)."""
        pid, self.pids[worker] = self.pids[worker], None
        return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])

    def close(self):
        """End the workers still computing (SIGTERM); the others end as their
        pipes close. Reap them all."""
        import signal

        for pipe in (*self.tasks, *self.results):
            _close(pipe)
        for worker, pid in enumerate(self.pids):
            if pid is not None:
                if worker in self.busy:
                    os.kill(pid, signal.SIGTERM)
                self._reap(worker)
        self.pids, self.tasks, self.results = [], [], []
        self.busy.clear()

    def __exit__(self, *exc):
        self.close()


class WriterProcess:
    """A GeoParquet file (:class:`oysterflow.geoparquet.Writer`) written part
    by part by a process forked from this one on entry.

    Forked before the command reads its input, the writer imports pyarrow
    and pyproj on the core the read leaves idle, and the command's process,
    which hands out the batches and collects them, never imports them. The
    writer checks the CRS (:meth:`check_crs`, by
    :func:`oysterflow.outlines.check_crs`) before it writes anything; the
    parts (:meth:`write`) pass pickled through a pipe, and the lines are
    rebuilt from their WKB there. :meth:`close` renames the file into place.
    On leaving the block by an error the writer is ended, and its temporary
    file removed; when this process dies (the pipe closes), the writer
    removes its temporary file and ends.

    Raises
    ------
    OysterflowError
        The writer's error (a refused CRS, a full disk), or its death (its
        exit status), at the next call after it.

    Examples
    --------
    >>> import tempfile
    >>> import numpy as np
    >>> from oysterflow import geoparquet
    >>> path = Path(tempfile.mkdtemp()) / "lines.parquet"
    >>> with WriterProcess(path) as out:
    ...     out.check_crs("EPSG:25833")
    ...     out.write({"n": np.array([1, 2])}, np.array([b"\\x01\\x01\\x00\\x00\\x00" + bytes(16),
    ...                                                 None], dtype=object))
    ...     out.close()
    >>> table, geometry, crs = geoparquet.read(path)
    >>> table.column("n").to_pylist(), geometry[0].wkt, crs.to_epsg()
    ([1, 2], 'POINT (0 0)', 25833)
    """

    def __init__(self, path):
        self.path = Path(path)
        self.pid = self.commands = self.replies = None

    def __enter__(self):
        commands_out, commands_in = os.pipe()
        replies_out, replies_in = os.pipe()
        self.pid = _fork((commands_out, replies_in), (commands_in, replies_out))
        if self.pid == 0:
            self._serve(commands_out, replies_in)
        self.commands, self.replies = open(commands_in, "wb"), open(replies_out, "rb")
        return self

    def check_crs(self, crs) -> None:
        """Have the writer check ``crs`` (as the input gives it) and write the
        file in it; waits for its verdict."""
        self._send(("crs", crs))
        self._reply()

    def write(self, columns: dict, wkb) -> None:
        """Send one part, ``columns`` and the lines' ISO ``wkb`` (None where
        there is no line), after :meth:`check_crs`."""
        self._send(("part", columns, wkb))

    def close(self) -> None:
        """Have the file renamed into place (after one part at least); waits
        for it, and for the writer's end."""
        self._send(("close",))
        self._reply()
        self._end()

    def _send(self, message):
        import pickle

        try:
            pickle.dump(message, self.commands, protocol=pickle.HIGHEST_PROTOCOL)
            self.commands.flush()
        except BrokenPipeError:
            self._reply()  # the error it ended with, or its death

    def _reply(self):
        import pickle

        try:
            ok, message = pickle.load(self.replies)
        except (EOFError, OSError, pickle.UnpicklingError):
            raise OysterflowError(f"the process writing {self.path.name} died (exit status "
                                  f"{self._end()})") from None
        if not ok:
            self._end()
            raise OysterflowError(message)

    def _end(self):
        """Close the pipes (a writer still waiting for parts removes its
        temporary file and ends) and wait for the writer's end; returns its
        exit status (negative: the signal)."""
        for pipe in (self.commands, self.replies):
            if pipe is not None:
                _close(pipe)
        self.commands = self.replies = None
        pid, self.pid = self.pid, None
        if pid is None:
            return None
        status = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
        if status < 0:  # killed: it could not remove its temporary file
            from oysterflow.atomic import temporary_path

            temporary_path(self.path, pid).unlink(missing_ok=True)
        return status

    def __exit__(self, kind, value, traceback):
        if kind is not None and self.pid is not None:
            import signal

            os.kill(self.pid, signal.SIGTERM)  # not to wait for its imports or its part
        self._end()

    def _serve(self, commands, replies):
        """The writer's life: answer the messages of ``commands``, then end
        the process (status 0 once the file is in place)."""
        import gc
        import pickle

        code = 1
        try:
            gc.freeze()  # as in the workers: the pages inherited stay shared
            with open(commands, "rb") as pipe, open(replies, "wb") as out:
                try:
                    code = self._write_all(pipe, out)
                except EOFError:  # the command ended, or left its block by an error
                    pass
                except Exception as exc:
                    pickle.dump((False, _error_message(exc)), out)
        finally:
            os._exit(code)

    def _write_all(self, pipe, out):
        """Check the CRS and write the parts as the messages of ``pipe`` ask,
        answering through ``out``; returns 0 once the file is in place."""
        import pickle

        import pyproj  # noqa: F401 (loads now, while the command reads)
        import shapely

        from oysterflow import geoparquet
        from oysterflow.outlines import check_crs

        _, crs = pickle.load(pipe)  # check_crs comes first
        # a refused CRS ends the writer before anything is written
        with geoparquet.Writer(self.path, crs=check_crs(crs)) as writer:
            pickle.dump((True, None), out)
            out.flush()
            # an EOFError leaves the block with the temporary file removed
            while (message := pickle.load(pipe))[0] == "part":
                writer.write(message[1], shapely.from_wkb(message[2]), message[2])
        pickle.dump((True, None), out)
        return 0
