"""The native table reader/writer (io/tables.py, pyarrow underneath): exact round trips, output precision as
printf prints it, and the line-by-line pass that names bad lines."""
import numpy as np
import pytest

from skinav_graph.core.errors import InputFileError
from skinav_graph.io.tables import format_table, read_table, rounded

COLS = ("t_s", "a_m", "b_mps")


def test_exact_tables_read_back_bit_for_bit(tmp_path):
    rng = np.random.default_rng(4)
    n = 3000
    data = np.column_stack([np.arange(n) * 0.01 + 1e5 / 3,
                            rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n),
                            rng.standard_normal(n)])
    data[::7, 2] = np.nan
    data[5, 1], data[6, 1] = 5e-324, -0.0
    (tmp_path / "x.csv").write_text(format_table(COLS, data, ["demo v1", "units in the names"]))
    got = read_table(tmp_path / "x.csv", COLS, kind="test", nan_ok=("b_mps",))
    for j, c in enumerate(COLS):
        np.testing.assert_array_equal(got[c], data[:, j])
    assert np.signbit(got["a_m"][6])
    np.testing.assert_array_equal(got["_line"], np.arange(n) + 4)      # two comments, the header, rows from 4
    assert got["_header_line"] == 3


@pytest.mark.parametrize("fmt", ["%.5f", "%.6f", "%.10f", "%.5g", "%.6g", "%.1g"])
def test_output_precision_is_what_printf_prints(fmt):
    rng = np.random.default_rng(9)
    x = np.concatenate([rng.standard_normal(20000) * 10.0 ** rng.integers(-25, 12, 20000),
                        [0.0, -0.0, 0.5, 2.5, 0.125, 1e300, 9703966.1136325, np.nan, np.inf]])
    expected = np.array([float(fmt % v) for v in x])
    np.testing.assert_array_equal(rounded(x, fmt), expected)
    with pytest.raises(ValueError, match="unsupported column format"):
        rounded(x, "%8.3e")


def test_rounded_columns_and_integers_in_the_text():
    text = format_table(("t_s", "x_m", "n"), np.array([[0.5, 1.23456789, 3.0], [1.0, -2e-9, np.nan]]),
                        ["c"], int_columns=("n",), formats=["%.6f", "%.5f", "%d"])
    assert text.splitlines() == ["# c", "t_s,x_m,n", "0.5,1.23457,3", "1,-0,-1"]


def test_comments_and_blank_lines_between_rows_keep_their_line_numbers(tmp_path):
    p = tmp_path / "y.csv"
    p.write_text("# head\nt_s,a_m,b_mps\n0.1,1,2\n\n# a note\n0.2,3,4\n   \n0.3,5,6\n")
    got = read_table(p, COLS, kind="test")
    np.testing.assert_array_equal(got["a_m"], [1.0, 3.0, 5.0])
    np.testing.assert_array_equal(got["_line"], [3, 6, 8])
    p.write_text("t_s,a_m,b_mps\n0.1,1,2\n0.2,3,4\n0.3,5,6\n0.3,7,8\n")
    with pytest.raises(InputFileError, match=r"y.csv, line 5: duplicate time stamp 0.3"):
        read_table(p, COLS, kind="test")


@pytest.mark.parametrize("row, message", [
    ("0.2,abc,4", r"line 3: column a_m: cannot read 'abc' as a number"),
    ("0.2,,4", r"line 3: column a_m: cannot read '' as a number"),
    ("0.2,3", r"line 3: expected 3 comma-separated values, found 2"),
    ("0.2,NA,4", r"line 3: column a_m: cannot read 'NA' as a number"),
    ("0.2,inf,4", r"line 3: column a_m: non-finite value inf"),
    ("0.2,nan,4", r"line 3: column a_m: non-finite value nan"),
])
def test_bad_rows_are_named_by_line(tmp_path, row, message):
    p = tmp_path / "bad.csv"
    p.write_text(f"t_s,a_m,b_mps\n0.1,1,2\n{row}\n0.3,5,6\n")
    with pytest.raises(InputFileError, match=message):
        read_table(p, COLS, kind="test")


def test_missing_header_and_no_rows(tmp_path):
    p = tmp_path / "e.csv"
    p.write_text("# only a comment\n\n")
    with pytest.raises(InputFileError, match="empty test file"):
        read_table(p, COLS, kind="test")
    p.write_text("t_s,a_m,b_mps\n")
    with pytest.raises(InputFileError, match="line 1: test file has a header but no data rows"):
        read_table(p, COLS, kind="test")
    p.write_bytes(b"t_s,a_m,b_mps\n0.1,1,\xff\n")
    with pytest.raises(InputFileError, match="cannot read test file"):
        read_table(p, COLS, kind="test")
