"""``oysterflow centerlines`` in worker processes: the same table on any
thread count, in the input's order, and a clear error, with no process left
behind, when a worker fails or the command is stopped."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import shapely

import oysterflow.centerline
from oysterflow import synth
from oysterflow.centerline import Params
from oysterflow.cli import main
from oysterflow.cli.centerlines import centerline_table
from oysterflow.cli.processes import Workers
from oysterflow.errors import OysterflowError
from oysterflow.outlines import read_outline_features, write_vector

CRS = "EPSG:25833"
X0 = 500000

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(),
                                reason="the processes are looked up in /proc")


def outlines(n, mix, seed=0):
    """``n`` outlines in a row, outline ``i`` centred at x = X0 + i: of the
    reef mix with a fifth of wide curved shells, or of 100-150 vertices."""
    rng = np.random.default_rng(seed)
    p = synth.random_shell_params(rng, n, wide_share=0.2 if mix == "reef" else 0.0)
    if mix == "simple":
        p["n_vertices"] = rng.integers(100, 151, n)
        p["jitter"] = np.zeros(n)
    return np.array([
        synth.shell(p["length"][i], p["width"][i], hinge_width=p["hinge_width"][i],
                    bend=p["bend"][i], bumps=p["bumps"][i], n_vertices=int(p["n_vertices"][i]),
                    jitter=p["jitter"][i], azimuth=rng.uniform(0, 360),
                    center=(X0 + i, 5300000), rng=rng).outline
        for i in range(n)
    ], dtype=object)


def written(tmp_path, geoms, ids=None, name="outlines"):
    path = tmp_path / f"{name}.gpkg"
    ids = np.arange(1, len(geoms) + 1) if ids is None else ids
    write_vector(path, geoms, {"shell_id": ids}, crs=CRS)
    return path


def children(pid=None):
    """Pids of the processes whose parent is ``pid`` (this process by default)."""
    pid = os.getpid() if pid is None else pid
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # ended meanwhile
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def running(needle):
    """Pids of the processes whose command line holds ``needle``."""
    found = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if needle.encode() in cmdline.read_bytes():
                found.append(int(cmdline.parent.name))
        except OSError:
            continue
    return found


@pytest.mark.parametrize("mix", ["reef", "simple"])
def test_the_table_is_the_same_on_1_2_and_3_threads_in_the_input_order(mix, tmp_path):
    geoms = outlines(120, mix)
    ids = np.random.default_rng(1).permutation(len(geoms)) + 1
    features = read_outline_features(written(tmp_path, geoms, ids))
    one, lines, wkb = centerline_table(features, Params(), threads=1, batch_size=25)
    assert one["shell_id"].tolist() == ids.tolist()
    assert (one["status"] == "ok").mean() > 0.95
    # each line lies on its own outline: the rows were not swapped
    ok = one["status"] == "ok"
    assert shapely.covers(shapely.buffer(geoms[ok], 1e-6), lines[ok]).all()
    for threads in (2, 3):
        other, other_lines, other_wkb = centerline_table(features, Params(), threads=threads,
                                                         batch_size=25)
        assert list(other) == list(one)
        for key in one:
            assert np.array_equal(other[key], one[key],
                                  equal_nan=one[key].dtype.kind == "f"), key
        assert list(other_wkb) == list(wkb)
        assert all(a is b is None or shapely.equals_exact(a, b, 0)
                   for a, b in zip(other_lines, lines, strict=True))
    assert children() == []


def test_without_fork_the_batches_run_on_threads_with_the_same_table(tmp_path, monkeypatch):
    import oysterflow.cli.centerlines as command

    features = read_outline_features(written(tmp_path, outlines(60, "reef")))
    one, _, wkb = centerline_table(features, Params(), threads=1, batch_size=25)
    monkeypatch.setattr(command, "FORK", False)
    monkeypatch.setattr(os, "fork", None)  # never called
    other, _, other_wkb = centerline_table(features, Params(), threads=2, batch_size=25)
    for key in one:
        assert np.array_equal(other[key], one[key], equal_nan=one[key].dtype.kind == "f"), key
    assert list(other_wkb) == list(wkb)


def test_the_command_writes_the_same_file_on_1_and_2_threads(tmp_path):
    # two batches of the command's 1000
    path = written(tmp_path, outlines(1030, "simple"))
    files = {}
    for threads in (1, 2):
        files[threads] = tmp_path / f"lines-{threads}.parquet"
        assert main(["centerlines", str(path), "-o", str(files[threads]), "-q",
                     "--threads", str(threads)]) == 0
    one, two = (pq.ParquetFile(files[t]) for t in (1, 2))
    assert two.metadata.num_row_groups == one.metadata.num_row_groups == 2
    assert two.metadata.metadata == one.metadata.metadata  # the geo metadata, bbox included
    assert two.read().equals(one.read())
    assert one.read(columns=["shell_id"]).column(0).to_pylist() == list(range(1, 1031))
    assert children() == []


def _failing_in(batch_start, batch_stop, fail):
    """``centerlines`` that calls ``fail()`` on the batch of the outlines
    centred from x = X0 + batch_start to X0 + batch_stop - 1."""
    real = oysterflow.centerline.centerlines

    def centerlines(polygons, params=None, **kw):
        x = shapely.get_x(shapely.centroid(polygons[~shapely.is_missing(polygons)])) - X0
        if len(x) and batch_start - 0.5 < x.min() < batch_stop - 0.5:
            fail()
        return real(polygons, params, **kw)

    return centerlines


def raise_value_error():
    raise ValueError("no triangulation")


def die():
    os.kill(os.getpid(), signal.SIGKILL)


@pytest.mark.parametrize("fail, match", [
    (raise_value_error, r"the central lines of features 21-30: ValueError: no triangulation "
                        r"\(test_cli_centerlines.py, line \d+, in raise_value_error\), in a "
                        r"worker process$"),
    (die, r"the central lines of features 21-30: its worker process died \(exit status -9\)$"),
])
def test_a_batch_that_fails_in_its_worker_gives_a_clear_error(fail, match, tmp_path,
                                                              monkeypatch):
    features = read_outline_features(written(tmp_path, outlines(60, "simple")))
    monkeypatch.setattr(oysterflow.centerline, "centerlines", _failing_in(20, 30, fail))
    parts = []
    with pytest.raises(OysterflowError, match=match):
        centerline_table(features, Params(), threads=2, batch_size=10,
                         part=lambda *rows: parts.append(rows))
    # the error is raised as it comes: of the rows before it, those come by then
    assert [p[0]["shell_id"][0] for p in parts] in ([], [1], [1, 11])
    assert children() == []  # the other worker ended too


def test_the_command_reports_a_worker_failure_without_a_traceback(tmp_path, monkeypatch,
                                                                  capsys):
    path = written(tmp_path, outlines(1010, "simple"))
    out = tmp_path / "lines.parquet"
    monkeypatch.setattr(oysterflow.centerline, "centerlines", _failing_in(0, 1000,
                                                                          raise_value_error))
    assert main(["centerlines", str(path), "-o", str(out), "--threads", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("oysterflow centerlines: error: the central lines of features 1-1000: "
                          "ValueError: no triangulation")
    assert "Traceback" not in err
    assert not out.exists() and list(tmp_path.glob("lines*")) == []
    assert children() == []


def test_workers_serve_items_in_order_and_a_worker_error_names_its_item():
    with Workers(abs, [-1, 2, -3, 4, -5], 2) as results:
        assert list(results) == [1, 2, 3, 4, 5]
    with Workers(abs, [-1, "x", -3], 2) as results, pytest.raises(OysterflowError) as error:
        list(results)
    assert error.value.index == 1
    assert str(error.value).startswith("TypeError: bad operand type for abs(): 'str'")
    assert children() == []


def _command(tmp_path, n, written_to=False):
    """The command on ``n`` outlines, once its writer and workers are under
    way (with ``written_to``, once the writer has written a part)."""
    path = written(tmp_path, outlines(n, "simple"))
    out = tmp_path / "stopped.parquet"
    proc = subprocess.Popen([sys.executable, "-m", "oysterflow", "centerlines", str(path), "-o",
                             str(out), "--threads", "2"], stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 60
    while len(children(proc.pid)) < 3 or (written_to and not list(tmp_path.glob(".stopped*"))):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.02)
    return proc, out


def _gone(needle, seconds=20):
    deadline = time.monotonic() + seconds
    while running(needle) and time.monotonic() < deadline:
        time.sleep(0.05)
    return running(needle) == []


def test_ctrl_c_stops_the_command_and_its_workers(tmp_path):
    proc, out = _command(tmp_path, 6000)
    os.killpg(proc.pid, signal.SIGINT)  # as the terminal sends it: to every process
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert err.strip().splitlines()[-1] == "oysterflow centerlines: interrupted"
    assert "Traceback" not in err
    assert list(tmp_path.glob("*stopped*")) == []  # nor its temporary file
    assert _gone(str(out))


def test_the_workers_end_when_the_command_is_killed(tmp_path):
    proc, out = _command(tmp_path, 6000, written_to=True)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    assert _gone(str(out))  # each ends once its batch is done
    # the writer removed the file it had begun
    assert list(tmp_path.glob("*stopped*")) == []


def _writer_failing(monkeypatch, fail, at_part=2):
    """geoparquet.Writer calling ``fail()`` on its part ``at_part``: a writer
    process forked after this inherits it."""
    from oysterflow import geoparquet

    real, parts = geoparquet.Writer.write, []

    def write(self, *rows):
        parts.append(1)
        if len(parts) == at_part:
            fail()
        real(self, *rows)

    monkeypatch.setattr(geoparquet.Writer, "write", write)


def disk_full():
    raise OSError(28, "No space left on device")


@pytest.mark.parametrize("fail, threads, message", [
    (die, 2, "the process writing lines.parquet died (exit status -9)"),
    (disk_full, 2, "[Errno 28] No space left on device"),
    (disk_full, 1, "[Errno 28] No space left on device"),  # the same, written here
])
def test_a_writer_that_fails_gives_a_clear_error_and_no_file(fail, threads, message, tmp_path,
                                                             monkeypatch, capsys):
    path = written(tmp_path, outlines(2010, "simple"))
    _writer_failing(monkeypatch, fail)
    out = tmp_path / "lines.parquet"
    assert main(["centerlines", str(path), "-o", str(out), "-q", "--threads", str(threads)]) == 2
    err = capsys.readouterr().err
    assert err == f"oysterflow centerlines: error: {message}\n"
    assert [p.name for p in tmp_path.iterdir()] == ["outlines.gpkg"]  # no temporary file
    assert children() == []


def test_the_writer_process_writes_the_file_the_writer_in_process_does(tmp_path):
    from oysterflow import geoparquet
    from oysterflow.cli.processes import WriterProcess

    lines = np.array([shapely.LineString([(0, 0), (1, 2)]), None,
                      shapely.LineString([(5, 5), (7, 3), (8, 8)])], dtype=object)
    parts = [({"shell_id": np.array([1, 2]), "status": np.array(["ok", "failed"], dtype=object)},
              lines[:2]),
             ({"shell_id": np.array([3]), "status": np.array(["ok"], dtype=object)}, lines[2:])]
    with geoparquet.Writer(tmp_path / "here.parquet", crs=CRS) as here:
        for columns, geometry in parts:
            here.write(columns, geometry)
    with WriterProcess(tmp_path / "forked.parquet") as forked:
        forked.check_crs(CRS)
        for columns, geometry in parts:
            forked.write(columns, shapely.to_wkb(geometry, flavor="iso"))
        forked.close()
    one, two = (pq.ParquetFile(tmp_path / f"{name}.parquet") for name in ("here", "forked"))
    assert two.read().equals(one.read())
    assert two.metadata.metadata == one.metadata.metadata
    assert two.metadata.num_row_groups == 2
    assert children() == []


def test_the_writer_process_refuses_a_crs_in_feet_before_writing(tmp_path):
    from oysterflow.cli.processes import WriterProcess

    with WriterProcess(tmp_path / "x.parquet") as out, pytest.raises(OysterflowError,
                                                                      match="has units"):
        out.check_crs("EPSG:2227")
    assert list(tmp_path.iterdir()) == [] and children() == []


@pytest.mark.parametrize("threads", [1, 2])
def test_an_output_under_a_file_is_a_clear_error(threads, tmp_path, capsys):
    path = written(tmp_path, outlines(20, "simple"))
    (tmp_path / "afile").write_text("")
    assert main(["centerlines", str(path), "-o", str(tmp_path / "afile" / "lines.parquet"),
                 "-q", "--threads", str(threads)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("oysterflow centerlines: error: [Errno 17] File exists: ")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "outlines.gpkg"]
    assert children() == []


def test_an_unreadable_input_ends_the_writer_process_too(tmp_path, capsys):
    (tmp_path / "broken.gpkg").write_bytes(b"not a GeoPackage")
    out = tmp_path / "lines.parquet"
    assert main(["centerlines", str(tmp_path / "broken.gpkg"), "-o", str(out),
                 "--threads", "2"]) == 2
    err = capsys.readouterr().err
    assert "cannot read outlines from" in err and "Traceback" not in err
    assert [p.name for p in tmp_path.iterdir()] == ["broken.gpkg"]
    assert children() == []
