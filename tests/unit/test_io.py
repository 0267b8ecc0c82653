"""Tests for pmsm.io.files: recorded-data reading, atomic table writing and the incremental Parquet sink."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import scipy.io as sio
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pmsm.io.files import ParquetSink, recover_parts, write_table
from pmsm.io.recorded import REQUIRED_COLUMNS, Recorded, RecordedDataError, read_recorded

HEADER = ",".join(REQUIRED_COLUMNS)
REQ = "required: " + ", ".join(REQUIRED_COLUMNS)


def _cols(n: int = 50, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    # awkward magnitudes so that any loss of precision shows
    scale = 10.0 ** rng.integers(-12, 12, size=n)
    return {
        "t": np.arange(n) * 125e-6,
        "i_alpha": rng.standard_normal(n) * scale,
        "i_beta": rng.standard_normal(n) / 3.0,
        "u_alpha": rng.standard_normal(n) * 1e-300,
        "u_beta": rng.standard_normal(n) * 1e300,
    }


def _check_same(rec: Recorded, cols: dict[str, np.ndarray]) -> None:
    assert isinstance(rec, Recorded)
    assert rec.t.dtype == rec.y.dtype == rec.u.dtype == np.float64
    assert rec.y.shape == rec.u.shape == (len(cols["t"]), 2)
    np.testing.assert_array_equal(rec.t, cols["t"])
    np.testing.assert_array_equal(rec.y, np.column_stack([cols["i_alpha"], cols["i_beta"]]))
    np.testing.assert_array_equal(rec.u, np.column_stack([cols["u_alpha"], cols["u_beta"]]))


def _err(path: Path, *needles: str) -> RecordedDataError:
    with pytest.raises(RecordedDataError) as info:
        read_recorded(path)
    msg = str(info.value)
    assert "\n" not in msg and "\r" not in msg, msg
    assert "Traceback" not in msg
    assert path.name in msg, msg
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"
    assert isinstance(info.value, ValueError)
    return info.value


def _csv(tmp_path: Path, text: str, name: str = "rec.csv") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text).lstrip("\n"))
    return p


# ---------------------------------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("ext", [".csv", ".parquet"])
def test_write_table_read_recorded_round_trip(tmp_path: Path, ext: str) -> None:
    cols = _cols()
    p = tmp_path / f"rec{ext}"
    write_table(p, cols)
    _check_same(read_recorded(p), cols)
    _check_same(read_recorded(str(p)), cols)


@settings(max_examples=25, deadline=None)
@given(arrays(np.float64, st.integers(2, 30), elements=st.floats(allow_nan=False, allow_infinity=False)))
def test_csv_round_trip_is_bit_exact_for_any_finite_floats(x: np.ndarray) -> None:
    import tempfile

    cols = {"t": np.arange(x.size, dtype=float), "i_alpha": x, "i_beta": -x, "u_alpha": x[::-1].copy(), "u_beta": x}
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "h.CSV"  # the extension is matched case-insensitively
        write_table(p, cols)
        rec = read_recorded(p)
    assert rec.y.tobytes() == np.column_stack([x, -x]).tobytes()  # -0.0 and subnormals included
    np.testing.assert_array_equal(rec.u[:, 0], x[::-1])


def test_mat_round_trip_variables_and_struct(tmp_path: Path) -> None:
    cols = _cols()
    sio.savemat(tmp_path / "vars.mat", cols)  # 1-D arrays are stored as 1xN
    _check_same(read_recorded(tmp_path / "vars.mat"), cols)
    sio.savemat(tmp_path / "cols.mat", {k: v[:, None] for k, v in cols.items()}, oned_as="column")
    _check_same(read_recorded(tmp_path / "cols.mat"), cols)
    sio.savemat(tmp_path / "struct.mat", {"rec": cols, "note": np.array([1.0])})
    _check_same(read_recorded(tmp_path / "struct.mat"), cols)


def test_mat_integer_vectors_are_accepted(tmp_path: Path) -> None:
    cols = {k: np.arange(4, dtype=np.int32) for k in REQUIRED_COLUMNS}
    sio.savemat(tmp_path / "i.mat", cols)
    rec = read_recorded(tmp_path / "i.mat")
    assert rec.t.dtype == np.float64
    np.testing.assert_array_equal(rec.t, np.arange(4.0))


def test_csv_text_written_by_hand(tmp_path: Path) -> None:
    p = _csv(
        tmp_path,
        """
         u_beta , extra,t ,i_alpha,  i_beta,u_alpha, note
        4,x,0,1,2,3,hello
        8, ,1e-3, -1.5 ,2.5,3.5,"a, b"

        """,
    )
    rec = read_recorded(p)
    np.testing.assert_array_equal(rec.t, [0.0, 1e-3])
    np.testing.assert_array_equal(rec.y, [[1.0, 2.0], [-1.5, 2.5]])
    np.testing.assert_array_equal(rec.u, [[3.0, 4.0], [3.5, 8.0]])


def test_csv_utf8_bom_is_tolerated(tmp_path: Path) -> None:
    p = tmp_path / "bom.csv"
    p.write_bytes(("\ufeff" + HEADER + "\n0,1,2,3,4\n1,1,2,3,4\n").encode())
    assert len(read_recorded(p)) == 2


def test_extra_columns_ignored_and_header_whitespace_tolerated_parquet(tmp_path: Path) -> None:
    cols = _cols(10)
    table = {f"  {k} ": v for k, v in cols.items()}
    table["label"] = np.array(["a"] * 10)
    table["nis"] = np.full(10, np.nan)  # non-finite values in other columns do not matter
    p = tmp_path / "x.parquet"
    write_table(p, table)
    _check_same(read_recorded(p), cols)


def test_parquet_numeric_strings_and_ints(tmp_path: Path) -> None:
    p = tmp_path / "s.parquet"
    table = {
        "t": pa.array([0, 1, 2]),
        "i_alpha": ["1.5", " 2", "3e-3"],
        "i_beta": pa.array([1, 2, 3], pa.int8()),
        "u_alpha": pa.array([1.0, 2.0, 3.0], pa.float32()),
        "u_beta": [0.0, 0.0, 0.0],
    }
    pq.write_table(pa.table(table), p)
    rec = read_recorded(p)
    np.testing.assert_array_equal(rec.t, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(rec.y[:, 0], [1.5, 2.0, 3e-3])


def test_simulated_trajectory_columns_read_back(tmp_path: Path) -> None:
    """A trajectory table (engine TRAJECTORY columns, u = NaN in the last row) reads back as recorded data, its
    measured currents y_alpha, y_beta as the measurement (its i_alpha, i_beta are the true currents)."""
    from pmsm.loop.engine import TRAJECTORY

    n = 20
    rng = np.random.default_rng(3)
    data = {c: rng.standard_normal(n) for c in TRAJECTORY}
    data["t"] = np.arange(n) * 125e-6
    data["u_alpha"][-1] = data["u_beta"][-1] = np.nan
    data["nis"][0] = np.nan
    for ext in (".csv", ".parquet", ".mat"):
        path = tmp_path / f"traj{ext}"
        write_table(path, data)
        rec = read_recorded(path)
        assert rec.measured == ("y_alpha", "y_beta")
        np.testing.assert_array_equal(rec.y, np.column_stack([data["y_alpha"], data["y_beta"]]))
        np.testing.assert_array_equal(rec.t, data["t"])
        np.testing.assert_array_equal(rec.u[:-1, 0], data["u_alpha"][:-1])
        assert np.isnan(rec.u[-1]).all()


def test_recorded_checks_shapes() -> None:
    with pytest.raises(ValueError, match="Recorded needs"):
        Recorded(t=np.zeros(3), y=np.zeros((3, 2)), u=np.zeros((2, 2)))
    rec = Recorded(t=np.zeros(3), y=np.zeros((3, 2)), u=np.zeros((3, 2)))
    with pytest.raises(AttributeError):
        rec.t = np.ones(3)  # type: ignore[misc]


# ---------------------------------------------------------------------------------------------------------- errors


def test_error_file_not_found(tmp_path: Path) -> None:
    e = _err(tmp_path / "nope.csv", "not found")
    assert e.path == str(tmp_path / "nope.csv")


def test_error_directory(tmp_path: Path) -> None:
    (tmp_path / "d.csv").mkdir()
    _err(tmp_path / "d.csv", "directory")


@pytest.mark.parametrize("name", ["rec.txt", "rec", "rec.xlsx"])
def test_error_unknown_extension(tmp_path: Path, name: str) -> None:
    p = tmp_path / name
    p.write_text(HEADER + "\n")
    _err(p, ".csv", ".parquet", ".mat")


@pytest.mark.parametrize("text", ["", "\n\n   \n"])
def test_error_empty_csv(tmp_path: Path, text: str) -> None:
    _err(_csv(tmp_path, text), "empty", "header")


def test_error_missing_header(tmp_path: Path) -> None:
    _err(_csv(tmp_path, "0,1,2,3,4\n1,1,2,3,4\n"), "no header", HEADER)


def test_error_semicolon_separated(tmp_path: Path) -> None:
    _err(_csv(tmp_path, "t;i_alpha;i_beta;u_alpha;u_beta\n0;1;2;3;4\n"), "';'", "commas")


def test_error_missing_columns_named_all(tmp_path: Path) -> None:
    e = _err(_csv(tmp_path, "t,I_alpha,i_beta,x\n0,1,2,3\n1,1,2,3\n"), "'i_alpha'", "'u_alpha'", "'u_beta'", REQ)
    msg = str(e)
    assert "case-sensitive" in msg and "'I_alpha'" in msg
    assert "'i_beta'," not in msg.split(";")[0]  # present columns are not reported missing
    assert e.column == "i_alpha"


def test_error_duplicate_column(tmp_path: Path) -> None:
    _err(_csv(tmp_path, "t,i_alpha,i_beta,u_alpha,u_beta,t\n0,1,2,3,4,5\n"), "'t'", "twice")


@pytest.mark.parametrize(
    ("body", "column", "row", "text"),
    [
        ("0,1,2,3,4\n1,1,abc,3,4\n", "i_beta", 2, "'abc'"),
        ("0,1,2,3,4\n1,1,2,3,4\n2,1,2,3,1.2.3\n", "u_beta", 3, "'1.2.3'"),
        ("x0,1,2,3,4\n1,1,2,3,4\n", "t", 1, "'x0'"),
        ("0,1,2,3,4\n1,1,2, ,4\n", "u_alpha", 2, "empty value"),
        ('0,1,2,3,4\n1,"a\nb",2,3,4\n', "i_alpha", 2, "'a\\nb'"),
    ],
)
def test_error_non_numeric_csv(tmp_path: Path, body: str, column: str, row: int, text: str) -> None:
    e = _err(_csv(tmp_path, HEADER + "\n" + body), f"'{column}'", f"data row {row}", text)
    assert (e.column, e.row) == (column, row)


def test_error_non_numeric_reports_first_row(tmp_path: Path) -> None:
    body = "0,1,2,3,4\n1,1,2,3,bad1\n2,bad2,2,3,4\n"
    _err(_csv(tmp_path, HEADER + "\n" + body), "'u_beta'", "data row 2", "bad1")


def test_error_row_with_wrong_field_count(tmp_path: Path) -> None:
    _err(_csv(tmp_path, HEADER + "\n0,1,2,3,4\n1,1,2\n"), "data row 2", "3 fields", "5")


@pytest.mark.parametrize(
    ("column", "row", "value"),
    [("i_alpha", 3, "nan"), ("u_beta", 2, "inf"), ("t", 1, "-inf"), ("u_alpha", 2, "NaN"), ("u_alpha", 4, "inf")],
)
def test_error_non_finite_csv(tmp_path: Path, column: str, row: int, value: str) -> None:
    rows = [["0", "1", "2", "3", "4"] for _ in range(4)]
    for k, r in enumerate(rows):
        r[0] = str(k)
    rows[row - 1][REQUIRED_COLUMNS.index(column)] = value
    p = _csv(tmp_path, HEADER + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    e = _err(p, f"'{column}'", f"data row {row}", "non-finite")
    assert e.row == row


def test_nan_u_allowed_only_in_last_row(tmp_path: Path) -> None:
    p = _csv(tmp_path, HEADER + "\n0,1,2,3,4\n1,1,2,nan,nan\n")
    rec = read_recorded(p)
    assert np.isnan(rec.u[-1]).all()
    _err(_csv(tmp_path, HEADER + "\n0,1,2,3,4\n1,nan,2,3,4\n"), "'i_alpha'", "data row 2")  # currents never


@pytest.mark.parametrize("body", ["", "0,1,2,3,4\n"])
def test_error_too_few_rows(tmp_path: Path, body: str) -> None:
    _err(_csv(tmp_path, HEADER + "\n" + body), "at least 2")


@pytest.mark.parametrize(("t", "row"), [("0,1,1,2", 3), ("0,2,1,3", 3), ("1,0,2,3", 2)])
def test_error_t_not_increasing(tmp_path: Path, t: str, row: int) -> None:
    body = "".join(f"{v},1,2,3,4\n" for v in t.split(","))
    e = _err(_csv(tmp_path, HEADER + "\n" + body), "strictly increasing", f"data row {row}")
    assert (e.column, e.row) == ("t", row)


def test_error_not_utf8_csv(tmp_path: Path) -> None:
    p = tmp_path / "bin.csv"
    p.write_bytes(b"\xff\xfe\x00\x01garbage")
    _err(p, "UTF-8")


def test_parquet_errors(tmp_path: Path) -> None:
    cols = _cols(5)
    p = tmp_path / "p.parquet"
    write_table(p, {k: v for k, v in cols.items() if k not in ("u_alpha", "i_beta")})
    _err(p, "missing columns", "'i_beta'", "'u_alpha'")

    bad = dict(cols)
    bad["i_beta"] = bad["i_beta"].copy()
    bad["i_beta"][3] = np.inf
    write_table(p, bad)
    _err(p, "'i_beta'", "data row 4", "non-finite")

    write_table(p, {k: v[:1] for k, v in cols.items()})
    _err(p, "1 data row", "at least 2")

    write_table(p, {**cols, "t": cols["t"][::-1].copy()})
    _err(p, "strictly increasing", "data row 2")

    pq.write_table(pa.table({**cols, "u_alpha": pa.array([1.0, None, 2.0, 3.0, 4.0])}), p)
    _err(p, "'u_alpha'", "data row 2", "null")

    pq.write_table(pa.table({**cols, "i_alpha": ["1", "2", "3", "oops", "5"]}), p)
    _err(p, "'i_alpha'", "data row 4", "'oops'")

    pq.write_table(pa.table({**cols, "t": pa.array([[1.0]] * 5)}), p)
    _err(p, "'t'", "type")

    pq.write_table(pa.table({**cols, "i_beta": pa.array([2**63 - 1] * 5, pa.uint64())}), p)  # beyond float64's 2^53
    _err(p, "'i_beta' (uint64)", "float64 cannot hold exactly", "store it as float64")


@pytest.mark.parametrize("ext", [".parquet", ".mat"])
@pytest.mark.parametrize("content", [b"", b"this is not a binary data file\n" * 20, b"PAR1\x00\x00garbagePAR1"])
def test_error_corrupt_binary_files(tmp_path: Path, ext: str, content: bytes) -> None:
    p = tmp_path / f"bad{ext}"
    p.write_bytes(content)
    _err(p, "not a readable")


def test_error_truncated_parquet(tmp_path: Path) -> None:
    p = tmp_path / "t.parquet"
    write_table(p, _cols(100))
    p.write_bytes(p.read_bytes()[:-30])
    _err(p, "not a readable")


def test_mat_errors(tmp_path: Path) -> None:
    cols = _cols(6)
    p = tmp_path / "m.mat"

    sio.savemat(p, {"T": cols["t"], "i_alpha": cols["i_alpha"]})
    _err(p, "missing variables", "'t'", "'u_beta'", "case-sensitive")

    sio.savemat(p, {**cols, "u_beta": cols["u_beta"][:5]})
    _err(p, "different lengths", "u_beta has 5", "t has 6")

    sio.savemat(p, {**cols, "i_beta": "text"})
    _err(p, "'i_beta'", "text")

    sio.savemat(p, {**cols, "u_alpha": np.ones((3, 2))})
    _err(p, "'u_alpha'", "3x2", "vector")

    sio.savemat(p, {**cols, "i_alpha": cols["i_alpha"] + 1j})
    _err(p, "'i_alpha'", "real")

    import scipy.sparse

    sio.savemat(p, {**cols, "i_beta": scipy.sparse.csc_matrix(cols["i_beta"].reshape(-1, 1))})
    _err(p, "'i_beta'", "sparse matrix", "full(x)")  # once called "a cell array"

    bad = {**cols, "u_alpha": cols["u_alpha"].copy()}
    bad["u_alpha"][2] = np.nan
    sio.savemat(p, bad)
    _err(p, "'u_alpha'", "data row 3", "non-finite")

    sio.savemat(p, {"rec": {k: v for k, v in cols.items() if k != "u_beta"}})
    _err(p, "missing struct field", "'rec.u_beta'")

    bad = {**cols, "t": cols["t"].copy()}
    bad["t"][4] = bad["t"][3]
    sio.savemat(p, {"rec": bad})
    _err(p, "'rec.t'", "strictly increasing", "data row 5")

    sio.savemat(p, {"a": {"t": 1.0}, "b": {"t": 2.0}})
    _err(p, "several struct")

    sio.savemat(p, {k: v[:1] for k, v in cols.items()})
    _err(p, "at least 2")


def test_mat_empty_file(tmp_path: Path) -> None:
    p = tmp_path / "e.mat"
    sio.savemat(p, {})
    _err(p, "no variables")


# ---------------------------------------------------------------------------------------------------------- write_table


def test_write_table_creates_parents_and_is_exact(tmp_path: Path) -> None:
    cols = {
        "a": np.array([0.1, 1 / 3, np.pi * 1e-200, -0.0, np.nan, np.inf]),
        "k": np.arange(6),
        "s": np.array(list("abcdef")),
    }
    p = tmp_path / "deep" / "er" / "x.csv"
    write_table(p, cols)
    lines = p.read_text().splitlines()
    assert lines[0] == "a,k,s"
    assert lines[1] == "0.1,0,a"
    back = np.array([float(line.split(",")[0]) for line in lines[1:]])
    np.testing.assert_array_equal(back, cols["a"])
    q = tmp_path / "deep2" / "x.parquet"
    write_table(q, cols)
    t = pq.read_table(q)
    np.testing.assert_array_equal(t.column("a").to_numpy(), cols["a"])
    np.testing.assert_array_equal(t.column("k").to_numpy(), cols["k"])
    assert t.column("s").to_pylist() == list("abcdef")


def test_write_table_float32_is_exact(tmp_path: Path) -> None:
    x = np.array([0.1, 1 / 3], dtype=np.float32)
    write_table(tmp_path / "f.csv", {"x": x})
    back = np.array([float(s) for s in (tmp_path / "f.csv").read_text().splitlines()[1:]])
    np.testing.assert_array_equal(back, x.astype(np.float64))


def test_write_table_rejects_bad_input(tmp_path: Path) -> None:
    for bad_path in (tmp_path / "x.txt", tmp_path / "x"):
        with pytest.raises(ValueError) as info:
            write_table(bad_path, {"a": np.zeros(2)})
        assert "\n" not in str(info.value) and ".csv" in str(info.value) and ".parquet" in str(info.value)
    with pytest.raises(ValueError, match="equal length"):
        write_table(tmp_path / "x.csv", {"a": np.zeros(2), "b": np.zeros(3)})
    with pytest.raises(ValueError, match="1-D"):
        write_table(tmp_path / "x.csv", {"a": np.zeros((2, 2))})
    with pytest.raises(ValueError, match="no columns"):
        write_table(tmp_path / "x.csv", {})
    assert list(tmp_path.iterdir()) == []


def test_write_table_leaves_no_temp_files(tmp_path: Path) -> None:
    for ext in (".csv", ".parquet"):
        write_table(tmp_path / f"x{ext}", _cols(5))
        write_table(tmp_path / f"x{ext}", _cols(7))  # overwrite in place
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.csv", "x.parquet"]
    assert len(read_recorded(tmp_path / "x.csv")) == 7


class _Boom:
    def __str__(self) -> str:
        raise KeyboardInterrupt("interrupted while writing")


def test_write_table_interrupted_csv_keeps_old_file(tmp_path: Path) -> None:
    p = tmp_path / "x.csv"
    write_table(p, _cols(5))
    before = p.read_bytes()
    col = np.empty(5, dtype=object)
    col[:] = [1.0, 2.0, 3.0, 4.0, _Boom()]
    with pytest.raises(KeyboardInterrupt):
        write_table(p, {"a": np.arange(5), "b": col})
    assert p.read_bytes() == before
    assert [q.name for q in tmp_path.iterdir()] == ["x.csv"]


def test_write_table_interrupted_parquet_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import pmsm.io.files as pio

    p = tmp_path / "x.parquet"
    write_table(p, _cols(5))
    before = p.read_bytes()

    def half_write(table: pa.Table, where: os.PathLike[str] | str) -> None:
        Path(where).write_bytes(b"PAR1 half a file")
        raise OSError("disk full")

    monkeypatch.setattr(pio.pq, "write_table", half_write)
    with pytest.raises(OSError, match="disk full"):
        write_table(p, _cols(9))
    assert p.read_bytes() == before
    assert [q.name for q in tmp_path.iterdir()] == ["x.parquet"]


# ---------------------------------------------------------------------------------------------------------- ParquetSink


def _chunk(k: int, n: int = 3) -> dict[str, np.ndarray]:
    run = np.arange(k * n, (k + 1) * n)
    return {"run": run, "loss": run * 0.5 + 0.1, "diverged": (run % 2).astype(float)}


def _expected(chunks: int, n: int = 3) -> dict[str, np.ndarray]:
    parts = [_chunk(k, n) for k in range(chunks)]
    return {c: np.concatenate([p[c] for p in parts]) for c in parts[0]}


def _assert_table(path: Path, chunks: int) -> None:
    t = pq.read_table(path)
    exp = _expected(chunks)
    assert t.column_names == list(exp)
    for c, v in exp.items():
        np.testing.assert_array_equal(t.column(c).to_numpy(), v)


def test_sink_writes_row_groups_and_cleans_up(tmp_path: Path) -> None:
    p = tmp_path / "out" / "study.parquet"
    with ParquetSink(p) as sink:
        for k in range(4):
            sink.write(_chunk(k))
        assert sink.rows_written == 12
    _assert_table(p, 4)
    assert pq.ParquetFile(p).metadata.num_row_groups == 4
    assert sorted(q.name for q in p.parent.iterdir()) == ["study.parquet"]
    assert sink.close() == p  # idempotent


def test_sink_keeps_rows_after_abandoned_sink(tmp_path: Path) -> None:
    """Simulated interruption in-process: the sink is never closed."""
    p = tmp_path / "study.parquet"
    sink = ParquetSink(p)
    sink.write(_chunk(0))
    sink.write(_chunk(1))
    del sink
    assert not p.exists()
    parts = tmp_path / "study.parts"
    assert len(list(parts.glob("part-*.parquet"))) == 2
    assert pq.read_table(parts).num_rows == 6  # readable while unfinished
    with pytest.raises(FileExistsError, match="recover_parts"):
        ParquetSink(p)
    assert recover_parts(p) == p
    _assert_table(p, 2)
    assert not parts.exists()
    assert recover_parts(p) is None


def test_sink_keeps_rows_after_killed_process(tmp_path: Path) -> None:
    """A real interruption: the writing process dies (os._exit) without closing; every finished chunk survives."""
    p = tmp_path / "study.parquet"
    code = textwrap.dedent(
        f"""
        import os, numpy as np
        from pmsm.io.files import ParquetSink
        sink = ParquetSink({str(p)!r})
        for k in range(3):
            run = np.arange(k * 3, (k + 1) * 3)
            sink.write({{"run": run, "loss": run * 0.5 + 0.1, "diverged": (run % 2).astype(float)}})
        os._exit(3)
        """
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert res.returncode == 3, res.stderr.decode()
    assert not p.exists()
    # resume appends after the recovered chunks
    with ParquetSink(p, resume=True) as sink:
        assert sink.rows_written == 9
        sink.write(_chunk(3))
    _assert_table(p, 4)


def test_sink_close_on_exception_keeps_rows(tmp_path: Path) -> None:
    p = tmp_path / "study.parquet"
    with pytest.raises(RuntimeError), ParquetSink(p) as sink:
        sink.write(_chunk(0))
        raise RuntimeError("run failed")
    _assert_table(p, 1)


def test_sink_schema_fixed_by_first_chunk(tmp_path: Path) -> None:
    p = tmp_path / "s.parquet"
    with ParquetSink(p) as sink:
        sink.write(_chunk(0))
        with pytest.raises(ValueError, match="missing"):
            sink.write({"run": np.arange(2)})
        with pytest.raises(ValueError, match="schema"):
            sink.write({"run": np.array([1.5, 2.5]), "loss": np.zeros(2), "diverged": np.zeros(2)})
        with pytest.raises(ValueError, match="equal length"):
            sink.write({"run": np.arange(2), "loss": np.zeros(3), "diverged": np.zeros(2)})
        c = _chunk(1)
        sink.write({"diverged": c["diverged"], "loss": c["loss"], "run": c["run"].astype(np.int32)})  # reordered, cast
    _assert_table(p, 2)
    assert pq.read_schema(p).field("run").type == pa.int64()
    with pytest.raises(ValueError, match="closed"):
        sink.write(_chunk(2))


def test_sink_empty_cases(tmp_path: Path) -> None:
    p = tmp_path / "e.parquet"
    assert ParquetSink(p).close() is None
    assert not p.exists()
    with ParquetSink(p) as sink:
        sink.write({"run": np.arange(0), "loss": np.zeros(0)})
    t = pq.read_table(p)
    assert t.num_rows == 0 and t.column_names == ["run", "loss"]
    with pytest.raises(ValueError, match=r"\.parquet"):
        ParquetSink(tmp_path / "x.csv")


# ------------------------------------------------------------------------------------------------ .mat, time base


def test_mat_output_round_trip_is_exact(tmp_path: Path) -> None:
    cols = _cols(40)
    p = tmp_path / "r.mat"
    write_table(p, {**cols, "extra_column": np.arange(40.0)})
    m = sio.loadmat(p)
    assert m["t"].shape == (40, 1)
    _check_same(read_recorded(p), cols)
    with pytest.raises(ValueError, match="not a MATLAB variable name"):
        write_table(p, {"bad name": np.zeros(3)})


def test_csv_written_in_blocks_is_the_same_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cols = _cols(50)
    write_table(tmp_path / "one.csv", cols)
    monkeypatch.setattr("pmsm.io.files._CSV_ROWS_PER_BLOCK", 7)
    write_table(tmp_path / "blocks.csv", cols)
    assert (tmp_path / "one.csv").read_bytes() == (tmp_path / "blocks.csv").read_bytes()


def test_a_file_with_only_one_of_the_simulated_measurements_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "half.csv"
    write_table(p, {**_cols(5), "y_alpha": np.zeros(5)})
    _err(p, "missing column 'y_beta'", "required: t, y_alpha, y_beta, u_alpha, u_beta")


def _rec(t) -> Recorded:
    t = np.asarray(t, dtype=float)
    n = t.size
    return Recorded(t=t, y=np.column_stack([np.arange(n), -np.arange(n)]).astype(float), u=np.ones((n, 2)))


def test_time_step_check() -> None:
    from pmsm.io.timebase import check_time_step

    check_time_step(_rec(np.arange(10) * 125e-6), 125e-6)
    check_time_step(_rec(np.arange(10) * 125e-6 * (1 + 5e-4)), 125e-6)  # within rtol = 1e-3
    with pytest.raises(RecordedDataError, match=r"t advances by 1 ms per row \(median\), but the drive samples every "
                       r"125 us \(motor.dt\); pass --resample"):  # fmt: skip
        check_time_step(_rec(np.arange(10) * 1e-3), 125e-6, name="r.csv")
    with pytest.raises(RecordedDataError, match=r"t looks like milliseconds; convert it to seconds \(divide t by "
                       r"1000: the drive's dt\)$"):  # fmt: skip
        check_time_step(_rec(np.arange(10) * 0.125), 125e-6)
    with pytest.raises(RecordedDataError, match=r"t looks like microseconds; .* by 1e\+06: the drive's dt\)$"):
        check_time_step(_rec(np.arange(10) * 125.0), 125e-6)
    with pytest.raises(RecordedDataError, match=r"milliseconds; .* by 1000: 100 us, then --resample onto dt\)$"):
        check_time_step(_rec(np.arange(10) * 0.1), 125e-6)  # 10 kHz written in ms: seconds first, then resample
    with pytest.raises(RecordedDataError, match="pass --resample"):  # 1 kHz in seconds: no unit to blame
        check_time_step(_rec(np.arange(10) * 1e-3), 125e-6)
    gap = np.arange(10) * 125e-6
    gap[6:] += 125e-6
    with pytest.raises(RecordedDataError, match=r"not evenly spaced: t advances by 250 us at data row 7") as e:
        check_time_step(_rec(gap), 125e-6)
    assert (e.value.column, e.value.row) == ("t", 7)


def test_resample_holds_voltages_and_interpolates_currents() -> None:
    from pmsm.io.timebase import resample

    rec = Recorded(
        t=np.array([0.0, 2.0, 4.0]),
        y=np.array([[0.0, 10.0], [2.0, 6.0], [4.0, 2.0]]),
        u=np.array([[1.0, -1.0], [3.0, -3.0], [np.nan, np.nan]]),
        measured=("y_alpha", "y_beta"),
    )
    r = resample(rec, 1.0)
    np.testing.assert_array_equal(r.t, [0.0, 1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(r.y, [[0, 10], [1, 8], [2, 6], [3, 4], [4, 2]])  # linear between samples
    np.testing.assert_array_equal(r.u[:4], [[1, -1], [1, -1], [3, -3], [3, -3]])  # u_k applied from t_k to t_k+1
    assert np.isnan(r.u[4]).all() and r.measured == ("y_alpha", "y_beta")
    assert len(resample(rec, 0.3)) == 14  # 0, 0.3, ..., 3.9
    assert len(resample(rec, 4 / 299)) == 300  # 100 rows per recorded row: the most
    with pytest.raises(RecordedDataError, match=r"would make 301 rows from 3 \(100.3 per row, more than 100\); a "
                       r"recording sampled every 2 s is too sparse"):  # fmt: skip
        resample(rec, 4 / 300)
    with pytest.raises(ValueError, match="dt must be a positive number"):
        resample(rec, 0.0)


def test_read_memory_estimates_the_row_count(tmp_path: Path) -> None:
    from pmsm.io.timebase import read_memory

    write_table(tmp_path / "r.csv", _cols(2000))
    write_table(tmp_path / "r.parquet", _cols(2000))
    per_row = 5 * (80 + 16)
    assert 0.8 * 2000 * per_row < read_memory(tmp_path / "r.csv") < 1.2 * 2000 * per_row
    assert read_memory(tmp_path / "r.parquet") == 2000 * 5 * 8 * 3
    assert read_memory(tmp_path / "missing.csv") == 0 and read_memory(tmp_path) == 0


# ------------------------------------------------------------------------------------------------------- atomic writes


def test_a_full_disk_names_the_file_and_the_mend_and_keeps_the_old_file(tmp_path: Path, monkeypatch) -> None:
    """A write the system refuses (ENOSPC) is one line naming the file being written, not its temporary, and what
    to do; pyarrow's own text ("Error writing bytes to file. Detail: [errno 28] ...") names neither."""
    import errno

    import pmsm.io.files as pio

    for ext in (".csv", ".parquet"):
        p = tmp_path / f"x{ext}"
        write_table(p, _cols(5))
        before = p.read_bytes()

        def full(*args, **kwargs):
            raise OSError(errno.ENOSPC, "Error writing bytes to file. Detail: [errno 28] No space left on device")

        with monkeypatch.context() as m:
            m.setattr(pio, "_write_csv", full)
            m.setattr(pio.pq, "write_table", full)
            with pytest.raises(pio.WriteError) as e:
                write_table(p, _cols(9))
        msg = str(e.value)
        assert msg.startswith(f"cannot write {p} (No space left on device); free space"), msg
        assert ".tmp" not in msg
        assert p.read_bytes() == before
    assert sorted(q.name for q in tmp_path.iterdir()) == ["x.csv", "x.parquet"]


def test_a_write_error_of_pyarrow_without_errno_attribute_is_recognised(tmp_path: Path, monkeypatch) -> None:
    import pmsm.io.files as pio

    def full(*args, **kwargs):
        raise pa.ArrowIOError("Error writing bytes to file. Detail: [errno 28] No space left on device")

    monkeypatch.setattr(pio.pq, "write_table", full)
    with pytest.raises(pio.WriteError, match=r"x.parquet \(No space left on device\); free space"):
        write_table(tmp_path / "x.parquet", _cols(3))


def _temp_of(pid: int, name: str = "run.csv") -> str:
    from pmsm.io.files import _host_tag

    return f".{name}.{_host_tag()}-{pid}.0123456789ab.tmp"


def test_a_killed_writers_temporary_is_removed_by_the_next_write_into_its_folder(tmp_path: Path) -> None:
    """kill -9 in the middle of a write leaves the hidden temporary (it can be hundreds of MB); the next atomic
    write into that folder, of any file, removes it, and keeps a running writer's and anything not ours."""
    code = textwrap.dedent(
        f"""
        import sys, time
        from pathlib import Path
        from pmsm.io.files import atomic_path
        with atomic_path(Path({str(tmp_path / "run.csv")!r})) as tmp:
            tmp.write_bytes(b"x" * 100000)
            print(tmp.name, flush=True)
            time.sleep(120)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        left = tmp_path / proc.stdout.readline().strip()  # type: ignore[union-attr]
        assert left.is_file() and left.name.startswith(".run.csv.")
    finally:
        proc.kill()  # SIGKILL: no cleanup runs
        proc.wait(timeout=30)
        proc.stdout.close()  # type: ignore[union-attr]
    assert left.is_file()  # what the tester found: nothing removes it ...
    running = tmp_path / _temp_of(os.getppid(), "other.parquet")  # a writer that is still alive
    running.write_bytes(b"in progress")
    foreign = tmp_path / ".notes.txt.abc.tmp"  # not our pattern
    foreign.write_bytes(b"someone else's")
    write_table(tmp_path / "unrelated.csv", _cols(3))  # ... until a write into its folder
    assert not left.exists()
    assert running.exists() and foreign.exists()
    assert sorted(q.name for q in tmp_path.iterdir()) == sorted([running.name, foreign.name, "unrelated.csv"])


def test_only_this_hosts_temporaries_are_judged_by_their_pid(tmp_path: Path) -> None:
    from pmsm.io.files import remove_stale_temporaries

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait(timeout=30)
    mine = tmp_path / _temp_of(dead.pid)
    other_host = tmp_path / f".run.csv.ffffffff-{dead.pid}.0123456789ab.tmp"
    if other_host.name == mine.name:  # pragma: no cover - this host's tag is ffffffff
        other_host = tmp_path / f".run.csv.00000000-{dead.pid}.0123456789ab.tmp"
    mine.write_bytes(b"a")
    other_host.write_bytes(b"b")
    assert remove_stale_temporaries(tmp_path) == [mine]
    assert other_host.exists()
