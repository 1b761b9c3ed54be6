"""Stand-data files: round trip, every validation error through the public entry points,
foreign CSVs through a mapping, safe writing."""

import math
import re
from tlw.plant.frozen_mapping import FrozenMapping
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tlw.plant import standdata
from tlw.plant.atomic import OutputExistsError
from tlw.plant.errors import StandDataError
from tlw.plant.standdata import (
    STANDARD_COLUMNS, UNITS, ColumnMapping, StandData, column_unit, read_stand_csv,
    write_stand_csv,
)

FS_HZ = 1000.0


def _frame(n=200, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS_HZ
    return pd.DataFrame({
        "time_s": t,
        "command_V": 5.0 * np.sin(2 * np.pi * 3.0 * t),
        "supply_pressure_Pa": 21e6 + 1e4 * rng.standard_normal(n),
        "pressure_1_Pa": 8e6 + 1e5 * rng.standard_normal(n),
        "pressure_2_Pa": 6e6 + 1e5 * rng.standard_normal(n),
        "stroke_m": 0.9 + 0.1 * np.sin(t),
        "piston_position_m": 0.1 + 0.1 * np.sin(t),
        "force_N": 1e4 * rng.standard_normal(n),
    })


METADATA = {
    "sample_rate_Hz": FS_HZ, "seed": 7, "created_by": "tlw simulate",
    "signal": {"kind": "prbs", "amplitude_V": 2.5, "levels": [-1, 1], "shift_register": 9},
    "params": {"name": "paper", "values": {"payload_kg": 0.0, "area_1_m2": 0.00114}},
    "load_mass_kg": 12.75, "stand": "Prüfstand 2", "calibrated": True, "note": None,
}


@pytest.fixture
def data():
    return StandData.from_frame(_frame(), METADATA)


def _write(path, lines):
    path.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    return path


def _tlw(path, rows, columns=("time_s", "command_V", "pressure_1_Pa"), metadata=None):
    """A tlw file with the given data lines (strings or tuples of cells)."""
    meta = '{"sample_rate_Hz": 1000.0}' if metadata is None else metadata
    body = [r if isinstance(r, str) else ",".join(str(c) for c in r) for r in rows]
    return _write(path, ["# tlw-stand-data 1", f"# metadata: {meta}", ",".join(columns), *body])


def _rows(n, fs=FS_HZ):
    return [(repr(k / fs), repr(0.5 * k), repr(1e5 + k)) for k in range(n)]


def _error(path, **kwargs):
    with pytest.raises(StandDataError) as info:
        read_stand_csv(path, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    return message


# -- round trip --------------------------------------------------------------------------------


def test_round_trip_is_bit_identical(tmp_path, data):
    path = write_stand_csv(tmp_path / "run.csv", data)
    back = read_stand_csv(path)
    assert back == data
    assert back.columns == data.columns == tuple(STANDARD_COLUMNS)
    a, b = data.frame.to_numpy(), back.frame.to_numpy()
    assert np.array_equal(a.view(np.int64), b.view(np.int64))       # every bit, -0.0 too
    assert back.metadata == data.metadata
    assert back.metadata_dict() == {**METADATA, "signal": {**METADATA["signal"]}}
    assert back.source == path


def test_file_layout(tmp_path, data):
    lines = write_stand_csv(tmp_path / "run.csv", data).read_text(encoding="ascii").splitlines()
    assert lines[0] == "# tlw-stand-data 1"
    assert lines[1].startswith('# metadata: {"sample_rate_Hz": 1000.0, "seed": 7, ')
    assert "Pr\\u00fcfstand" in lines[1]                          # the file is pure ASCII
    assert lines[2] == ",".join(STANDARD_COLUMNS)
    assert lines[3].startswith("0.0,0.0,")
    assert len(lines) == 3 + data.n_samples


@pytest.mark.parametrize("scale", [1e-300, 1e-12, 1e-5, 1e-3, 1.0, 1e4, 1e15, 1e16, 1e22, 1e300])
def test_floats_are_written_as_repr(tmp_path, scale):
    # The vectorised formatter must print exactly Python's shortest round-trip repr().
    rng = np.random.default_rng(int(-math.log10(scale) * 10 + 3000))
    n = 3000
    values = np.column_stack([
        np.arange(n) / 1024.0,
        scale * rng.standard_normal(n),
        np.round(scale * rng.standard_normal(n), 3),
        scale * rng.integers(-10**6, 10**6, n) / 8.0,
        np.exp(rng.uniform(-700.0, 700.0, n)) * rng.choice([-1.0, 1.0], n),
        rng.integers(0, 2**62, n).view(np.float64),                  # random bit patterns
    ])
    values[:6, 1:] = [[0.0, -0.0, 5e-324, 1.7976931348623157e308, 2.0 ** -1022],
                      [0.1, 0.3, 2 / 3, 680850748496826.25, 9.5],
                      [1e-4, 1e-5, 1e15, 1e16, 99999999999999999.0],
                      [0.5, 1.0, 1234.0, -2.5, 1e23],
                      [1e-290, 1e290, 1e-291, 1e291, 0.125],
                      [123456789012345678.0, 9.999999999999999e22, 1e-7, 4.35, 0.015]]
    values = values[np.isfinite(values).all(axis=1)]
    names = ["time_s", "a_V", "b_V", "c_V", "d_V", "e_V"]
    data = StandData.from_frame(pd.DataFrame(values, columns=names), {"sample_rate_Hz": 1024})
    path = write_stand_csv(tmp_path / "f.csv", data)
    lines = path.read_text().splitlines()[3:]
    expected = [",".join(map(repr, row)) for row in values.tolist()]
    assert lines == expected
    back = read_stand_csv(path).frame.to_numpy()
    assert np.array_equal(back.view(np.int64), values.view(np.int64))


def test_fast_path_on_a_larger_file(tmp_path):
    # The pandas C-engine path on 50,000 rows; the 1e6-row timing is measured by hand.
    frame = _frame(n=50_000, seed=3)
    data = StandData.from_frame(frame, {"sample_rate_Hz": FS_HZ})
    back = read_stand_csv(write_stand_csv(tmp_path / "big.csv", data))
    assert back == data and back.n_samples == 50_000


# -- StandData ---------------------------------------------------------------------------------


def test_properties(data):
    assert data.sample_rate_Hz == 1000.0
    assert data.n_samples == len(data) == 200
    assert data.time_s[1] == 0.001
    assert data["force_N"].shape == (200,)
    assert "200 samples x 8 columns at 1000 Hz" in repr(data)
    with pytest.raises(KeyError, match="no column 'p_Pa'; columns are time_s, command_V"):
        data["p_Pa"]


def test_is_read_only(data):
    with pytest.raises(ValueError, match="read-only"):
        data.frame.iloc[0, 1] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        data.time_s[0] = 1.0
    with pytest.raises(TypeError):
        data.metadata["seed"] = 8
    with pytest.raises(TypeError):
        data.metadata["signal"]["kind"] = "sine"
    assert isinstance(data.metadata["signal"]["levels"], tuple)
    with pytest.raises(AttributeError):
        data.source = "x"
    copy = data.to_pandas()
    copy.iloc[0, 1] = 99.0
    assert data.frame.iloc[0, 1] == 0.0
    mutable = data.metadata_dict()
    mutable["signal"]["levels"].append(3)
    assert data.metadata["signal"]["levels"] == (-1, 1)


def test_frame_is_copied_and_time_moved_first():
    frame = _frame()[["command_V", "time_s"]]
    data = StandData.from_frame(frame, {"sample_rate_Hz": 1000})
    frame.iloc[0, 0] = 42.0
    assert data.columns == ("time_s", "command_V")
    assert data["command_V"][0] == 0.0


def test_time_index_is_accepted():
    data = StandData.from_frame(_frame().set_index("time_s"))
    assert data.columns[0] == "time_s"


def test_sample_rate_derived_when_missing():
    data = StandData.from_frame(_frame()[["time_s", "force_N"]], {"seed": 1})
    assert data.metadata["sample_rate_Hz"] == 1000.0
    assert list(data.metadata) == ["sample_rate_Hz", "seed"]


def test_numpy_metadata_values_become_json():
    meta = {"sample_rate_Hz": np.float64(1000.0), "n": np.int64(3), "v": np.array([1.5, 2.0]),
            "ok": np.bool_(True)}
    data = StandData.from_frame(_frame()[["time_s", "force_N"]], meta)
    assert data.metadata == {"sample_rate_Hz": 1000.0, "n": 3, "v": (1.5, 2.0), "ok": True}
    assert type(data.metadata["n"]) is int


def test_with_metadata(data):
    other = data.with_metadata(load_mass_kg=20.0)
    assert other.metadata["load_mass_kg"] == 20.0 and data.metadata["load_mass_kg"] == 12.75
    with pytest.raises(StandDataError, match="sample_rate_Hz = 10.0 disagrees"):
        data.with_metadata(sample_rate_Hz=10.0)


def test_equality_ignores_source_and_compares_values(data, tmp_path):
    assert data == StandData(data.frame, data.metadata, tmp_path / "x.csv")
    assert data != data.with_metadata(seed=8)
    changed = data.to_pandas()
    changed.iloc[5, 2] += 1.0
    assert data != StandData.from_frame(changed, data.metadata)


def _frame_error(frame, metadata=None):
    with pytest.raises(StandDataError) as info:
        StandData.from_frame(frame, metadata)
    return str(info.value)


def test_frame_errors():
    t = np.arange(5) / 1000.0
    assert _frame_error(pd.DataFrame({"t": t})) == (
        "frame column 't': expected a name of letters, digits and '_' ending in a unit "
        "suffix (" + ", ".join("_" + s for s in standdata.UNIT_SUFFIXES) + "), got 't'")
    assert _frame_error(pd.DataFrame({"force_N": t})) == (
        "frame: missing required column 'time_s' (got 'force_N')")
    dup = pd.DataFrame(np.zeros((5, 3)), columns=["time_s", "force_N", "force_N"])
    assert _frame_error(dup) == ("frame column 'force_N': duplicated column name "
                                 "(columns 2 and 3)")
    assert _frame_error(pd.DataFrame({"time_s": t, "x_V": ["a"] * 5})).startswith(
        "frame column 'x_V': expected numbers, got dtype ")        # 'str' in pandas 3
    bad = pd.DataFrame({"time_s": t, "x_V": [0, 1, np.nan, 3, 4]})
    assert _frame_error(bad) == "frame row 2 column 'x_V': expected a finite number, got nan"
    back = pd.DataFrame({"time_s": [0.0, 0.001, 0.003, 0.002]})
    assert _frame_error(back) == ("frame row 3 column 'time_s': expected increasing time "
                                  "stamps, got 0.002 after 0.003 on row 2")
    assert _frame_error(pd.DataFrame({"time_s": [0.0]})) == (
        "frame: expected at least 2 samples, got 1")
    assert "irregular sampling" in _frame_error(pd.DataFrame({"time_s": [0, 1, 2, 3.5, 4.5]}))
    assert _frame_error(pd.DataFrame({"time_s": t}), {"sample_rate_Hz": -1}) == (
        "metadata: sample_rate_Hz: expected a positive number, got -1")
    assert _frame_error(pd.DataFrame({"time_s": t}), {"x": {"y": math.inf}}) == (
        "metadata['x']['y']: expected a finite number, got inf")
    assert _frame_error(pd.DataFrame({"time_s": t}), {"x": object()}) == (
        "metadata['x']: expected a JSON value (str, number, bool, None, list or dict), "
        "got object")
    assert _frame_error(pd.DataFrame({"time_s": t}), {"x": {1: 2}}) == (
        "metadata['x']: expected str keys, got 1")
    with pytest.raises(TypeError, match="expected a pandas DataFrame, got dict"):
        StandData({"time_s": t})


# -- file errors -------------------------------------------------------------------------------


def test_missing_file(tmp_path):
    assert _error(tmp_path / "nope.csv") == f"{tmp_path / 'nope.csv'}: cannot read the stand-data file: no such file"


def test_directory(tmp_path):
    assert _error(tmp_path) == f"{tmp_path}: expected a stand-data file, got a directory"


def test_empty_file(tmp_path):
    path = tmp_path / "e.csv"
    path.write_text("")
    assert _error(path) == f"{path}: empty file"


def test_plain_csv_needs_a_mapping(tmp_path):
    path = _write(tmp_path / "p.csv", ["time_s,force_N", "0,1", "0.001,2"])
    assert _error(path) == (f"{path} line 1: expected '# tlw-stand-data 1', got "
                            "'time_s,force_N'; a CSV from another stand needs a column "
                            "mapping (tlw identify --mapping FILE.toml; "
                            "mapping=ColumnMapping(...) in Python)")


def test_wrong_format_version(tmp_path):
    path = _write(tmp_path / "v.csv", ["# tlw-stand-data 2", '# metadata: {}', "time_s"])
    assert _error(path) == (f"{path} line 1: unsupported format version '2' (this tlw reads "
                            "version 1)")


def test_other_comment_first_line(tmp_path):
    path = _write(tmp_path / "c.csv", ["# exported by LabVIEW", "time_s", "0"])
    assert _error(path) == (f"{path} line 1: expected '# tlw-stand-data 1', got "
                            "'# exported by LabVIEW'")


@pytest.mark.parametrize("line2, expected", [
    ("time_s,command_V", "line 2: expected '# metadata: {...json...}', got 'time_s,command_V'"),
    ('# metadata: {"sample_rate_Hz": 1000.0,', "line 2: metadata is not valid JSON: "),
    ("# metadata: [1000.0]", "line 2: metadata: expected a JSON object, got list"),
    ('# metadata: {"seed": 1}', "line 2: metadata: missing required key 'sample_rate_Hz'"),
    ('# metadata: {"sample_rate_Hz": 0}',
     "line 2: sample_rate_Hz: expected a positive number, got 0"),
    ('# metadata: {"sample_rate_Hz": "1 kHz"}',
     "line 2: sample_rate_Hz: expected a positive number, got '1 kHz'"),
    ('# metadata: {"sample_rate_Hz": NaN}',
     "line 2: metadata is not valid JSON: NaN is not valid JSON"),
])
def test_bad_metadata_line(tmp_path, line2, expected):
    path = _write(tmp_path / "m.csv", ["# tlw-stand-data 1", line2, "time_s", "0", "0.001"])
    assert _error(path).startswith(f"{path} {expected}")


def test_metadata_line_missing_at_end_of_file(tmp_path):
    path = _write(tmp_path / "m.csv", ["# tlw-stand-data 1"])
    assert _error(path) == (f"{path} line 2: expected '# metadata: {{...json...}}', got end of "
                            "file")


def test_missing_header(tmp_path):
    path = _write(tmp_path / "h.csv", ["# tlw-stand-data 1", '# metadata: {"sample_rate_Hz": 1}'])
    assert _error(path) == (f"{path} line 3: missing header line (expected column names such "
                            "as 'time_s,command_V,...')")


def test_missing_time_column(tmp_path):
    path = _tlw(tmp_path / "t.csv", [("0", "1")], columns=("command_V", "force_N"))
    assert _error(path) == (f"{path} line 3: missing required column 'time_s' (got "
                            "'command_V', 'force_N')")


def test_column_without_unit(tmp_path):
    path = _tlw(tmp_path / "u.csv", [], columns=("time_s", "pressure", "force_N"))
    assert _error(path).startswith(f"{path} line 3 column 'pressure': expected a name of "
                                   "letters, digits and '_' ending in a unit suffix (_s, _Hz,")


def test_duplicated_column(tmp_path):
    path = _tlw(tmp_path / "d.csv", [], columns=("time_s", "force_N", "command_V", "force_N"))
    assert _error(path) == (f"{path} line 3 column 'force_N': duplicated column name (columns "
                            "2 and 4)")


def test_empty_column_name(tmp_path):
    path = _tlw(tmp_path / "d.csv", [], columns=("time_s", "", "force_N"))
    assert _error(path) == f"{path} line 3 column 2: expected a column name, got an empty field"


def test_non_numeric_cell_names_file_line_and_column(tmp_path):
    rows = _rows(1100)
    rows[1042 - 4] = (rows[1038][0], rows[1038][1], "n/a")            # line 1042 of the file
    path = _tlw(tmp_path / "file.csv", rows)
    assert _error(path) == (f"{path} line 1042 column 'pressure_1_Pa': expected a number, "
                            "got 'n/a'")


@pytest.mark.parametrize("cell, expected", [
    ("", "expected a number, got ''"),
    ("1,5", None),                          # becomes an extra field
    ("nan", "expected a finite number, got 'nan'"),
    ("-inf", "expected a finite number, got '-inf'"),
    ("1e999", "expected a finite number, got '1e999'"),
    ("0x1F", "expected a number, got '0x1F'"),
    ("1_000", "expected a number, got '1_000'"),
])
def test_bad_cells(tmp_path, cell, expected):
    rows = _rows(10)
    rows[6] = (rows[6][0], cell, rows[6][2])
    path = _tlw(tmp_path / "c.csv", rows)
    message = _error(path)
    if expected is None:
        assert message == f"{path} line 10: expected 3 comma-separated fields, got 4"
    else:
        assert message == f"{path} line 10 column 'command_V': {expected}"


def test_truncated_last_line(tmp_path):
    rows = _rows(10)
    rows[-1] = f"{rows[-1][0]},{rows[-1][1][:2]}"
    path = _tlw(tmp_path / "t.csv", rows)
    path.write_text(path.read_text().rstrip("\n"))                    # cut mid-line
    assert _error(path) == (f"{path} line 13: expected 3 comma-separated fields, got 2 "
                            "(truncated line?)")


def test_too_few_samples(tmp_path):
    assert _error(_tlw(tmp_path / "a.csv", [])) == (
        f"{tmp_path / 'a.csv'}: expected at least 2 samples, got 0")
    assert _error(_tlw(tmp_path / "b.csv", _rows(1))) == (
        f"{tmp_path / 'b.csv'}: expected at least 2 samples, got 1")


def test_time_going_backwards(tmp_path):
    rows = _rows(20)
    rows[12], rows[13] = rows[13], rows[12]
    path = _tlw(tmp_path / "b.csv", rows)
    assert _error(path) == (f"{path} line 17 column 'time_s': expected increasing time stamps, "
                            "got 0.012 after 0.013 on line 16")


def test_duplicated_time_stamp(tmp_path):
    rows = _rows(20)
    rows[8] = (rows[7][0],) + rows[8][1:]
    path = _tlw(tmp_path / "d.csv", rows)
    assert _error(path) == (f"{path} line 12 column 'time_s': duplicated time stamp 0.007 "
                            "(also on line 11)")


def test_line_numbers_count_blank_lines(tmp_path):
    rows = _rows(20)
    rows.insert(5, "")
    rows[15] = (rows[15][0], "oops", rows[15][2])
    path = _tlw(tmp_path / "b.csv", rows)
    assert _error(path) == f"{path} line 19 column 'command_V': expected a number, got 'oops'"


def _irregular_rows():
    t = np.arange(50) / FS_HZ
    t[30:] += 0.0004                                                 # a 1.4 ms step at line 34
    return t, [(repr(v), repr(2.0 * v), repr(1e5 - v)) for v in t.tolist()]


def test_irregular_sampling(tmp_path):
    _, rows = _irregular_rows()
    path = _tlw(tmp_path / "i.csv", rows)
    assert _error(path) == (
        f"{path} line 34 column 'time_s': irregular sampling: time step 0.0014 s deviates "
        "from the median step 0.001 s by 0.4 relative (tolerance 1e-06); pass "
        "resample='linear' to resample onto a uniform 1000 Hz grid")


def test_resample_linear(tmp_path):
    t, rows = _irregular_rows()
    data = read_stand_csv(_tlw(tmp_path / "i.csv", rows), resample="linear")
    grid = np.arange(50) / FS_HZ
    assert data.n_samples == 50
    np.testing.assert_allclose(data.time_s, grid, rtol=0, atol=1e-15)    # k/fs to 1 ulp
    # Linear signals are reproduced by linear interpolation up to rounding (1e-12 relative).
    np.testing.assert_allclose(data["command_V"], 2.0 * data.time_s, rtol=1e-12, atol=1e-15)
    info = data.metadata["resampled"]
    assert info["method"] == "linear" and info["original_samples"] == 50
    assert info["max_step_deviation"] == pytest.approx(0.4)
    assert data.metadata["sample_rate_Hz"] == 1000.0


def test_resample_leaves_regular_data_alone(tmp_path):
    data = read_stand_csv(_tlw(tmp_path / "r.csv", _rows(30)), resample="linear")
    assert "resampled" not in data.metadata


def test_resampled_record_round_trips(tmp_path):
    _, rows = _irregular_rows()
    data = read_stand_csv(_tlw(tmp_path / "i.csv", rows), resample="linear")
    assert read_stand_csv(write_stand_csv(tmp_path / "o.csv", data)) == data


def test_float_print_rounding_is_allowed(tmp_path):
    # Time stamps computed as a running sum carry rounding errors far below 1e-6 relative.
    t = np.cumsum(np.full(5000, 1e-4)) - 1e-4
    rows = [(repr(v), "0", "0") for v in t.tolist()]
    assert read_stand_csv(_tlw(tmp_path / "s.csv", rows,
                               metadata='{"sample_rate_Hz": 10000}')).n_samples == 5000


def test_sample_rate_disagrees_with_time_stamps(tmp_path):
    path = _tlw(tmp_path / "r.csv", _rows(30), metadata='{"sample_rate_Hz": 500.0}')
    assert _error(path) == (f"{path} line 2: sample_rate_Hz = 500.0 disagrees with the time "
                            "stamps (median step 0.001 s, i.e. 1000 Hz)")


def test_bad_arguments(tmp_path):
    path = _tlw(tmp_path / "a.csv", _rows(3))
    with pytest.raises(ValueError, match="resample: expected one of \\[None, 'linear'\\]"):
        read_stand_csv(path, resample="cubic")
    with pytest.raises(TypeError, match="mapping: expected a ColumnMapping, got dict"):
        read_stand_csv(path, mapping={})


# -- writing -----------------------------------------------------------------------------------


def test_no_overwrite_without_force(tmp_path, data):
    path = tmp_path / "run.csv"
    path.write_text("precious")
    with pytest.raises(OutputExistsError, match=re.escape(f"{path} exists; pass --force")):
        write_stand_csv(path, data)
    assert path.read_text() == "precious"
    write_stand_csv(path, data, force=True)
    assert read_stand_csv(path) == data


def test_crash_while_writing_leaves_nothing(tmp_path, data, monkeypatch):
    def rows_then_crash(values):
        yield b"0.0,1.0\n"
        raise KeyboardInterrupt

    monkeypatch.setattr(standdata, "_csv_rows", rows_then_crash)
    with pytest.raises(KeyboardInterrupt):
        write_stand_csv(tmp_path / "run.csv", data)
    assert list(tmp_path.iterdir()) == []


def test_write_needs_stand_data(tmp_path):
    with pytest.raises(TypeError, match="data: expected StandData, got DataFrame"):
        write_stand_csv(tmp_path / "x.csv", _frame())


# -- foreign CSVs ------------------------------------------------------------------------------

FOREIGN = [
    "Messung Prüfstand 2; exportiert 2024-05-01",
    "Kanal;Einheit",
    "t [ms];p_A [bar];pos [mm];status;F [kN]",
    "# Start",
    "0,0;12,5;100,25;ok;1,5",
    "0,5;12,75;100,5;ok;1,25",
    "1,0;13,0;100,75;ok;-0,5",
    "1,5;13,5;101,0;warn;0,0",
]


def _mapping(**changes):
    settings = dict(columns={"t [ms]": ("time_s", "ms"), "p_A [bar]": ("pressure_1_Pa", "bar"),
                             "pos [mm]": ("stroke_m", "mm"), "F [kN]": ("force_N", "kN")},
                    delimiter=";", decimal=",", comment="#", skip_rows=2)
    settings.update(changes)
    return ColumnMapping(**settings)


def _cells(column):
    return np.array([float(line.split(";")[column].replace(",", ".")) for line in FOREIGN[4:]])


def test_foreign_csv_is_converted_to_si(tmp_path):
    path = _write(tmp_path / "foreign.csv", FOREIGN)
    data = read_stand_csv(path, mapping=_mapping())
    assert data.columns == ("time_s", "pressure_1_Pa", "stroke_m", "force_N")
    # Same parse and one multiplication by the factor: bit-identical.
    assert np.array_equal(data.time_s, _cells(0) * 1e-3)
    assert np.array_equal(data["pressure_1_Pa"], _cells(1) * 1e5)
    assert np.array_equal(data["stroke_m"], _cells(2) * 1e-3)
    assert np.array_equal(data["force_N"], _cells(4) * 1e3)
    assert data.sample_rate_Hz == 2000.0
    assert data.metadata["source_file"] == "foreign.csv"
    assert ColumnMapping.from_dict(data.metadata_dict()["mapping"]).entries == _mapping().entries
    # ... and written in the tlw format it reads back without a mapping.
    assert read_stand_csv(write_stand_csv(tmp_path / "tlw.csv", data)) == data


def test_foreign_time_column_given_separately(tmp_path):
    path = _write(tmp_path / "f.csv", ["time,x_mm", "0,1", "1,2", "2,3"])
    mapping = ColumnMapping({"x_mm": ("stroke_m", "mm")}, time_column="time", time_unit="min")
    data = read_stand_csv(path, mapping=mapping)
    assert data.columns == ("time_s", "stroke_m")
    assert list(data.time_s) == [0.0, 60.0, 120.0]
    assert data.sample_rate_Hz == pytest.approx(1 / 60, rel=1e-12)   # rounded to 12 digits


def test_foreign_bad_cell_names_the_real_line(tmp_path):
    lines = list(FOREIGN)
    lines[6] = "1,0;defekt;100,75;ok;-0,5"
    path = _write(tmp_path / "f.csv", lines)
    message = _error(path, mapping=_mapping())
    assert message == f"{path} line 7 column 'p_A [bar]': expected a number, got 'defekt'"


def test_foreign_unmapped_columns_may_hold_text(tmp_path):
    path = _write(tmp_path / "f.csv", FOREIGN)
    assert "status" not in read_stand_csv(path, mapping=_mapping()).columns


def test_foreign_irregular_time_names_the_line(tmp_path):
    lines = FOREIGN + ["2,5;13,5;101,0;ok;0,0"]                    # 1.0 ms step
    path = _write(tmp_path / "f.csv", lines)
    assert _error(path, mapping=_mapping()).startswith(
        f"{path} line 9 column 't [ms]': irregular sampling")


def test_foreign_missing_column(tmp_path):
    path = _write(tmp_path / "f.csv", FOREIGN)
    mapping = _mapping(columns={"t [ms]": ("time_s", "ms"), "p_B [bar]": ("pressure_2_Pa", "bar")})
    assert _error(path, mapping=mapping) == (
        f"{path} line 3: column 'p_B [bar]' of the mapping not found (columns: 't [ms]', "
        "'p_A [bar]', 'pos [mm]', 'status', 'F [kN]')")


def test_tlw_file_with_a_mapping(tmp_path, data):
    path = write_stand_csv(tmp_path / "run.csv", data)
    assert _error(path, mapping=_mapping()) == (f"{path}: is a tlw stand-data file; read it "
                                                "without mapping=")


@pytest.mark.parametrize("unit, column, value, si", [
    # Exact definitions: 1 in = 0.0254 m, 1 lbf = 0.45359237 kg * 9.80665 m/s^2 (NIST SP 811).
    ("us", "time_s", 250.0, 250e-6),
    ("min", "time_s", 2.0, 120.0),
    ("kPa", "pressure_1_Pa", 3.0, 3e3),
    ("MPa", "pressure_1_Pa", 21.0, 21e6),
    ("mbar", "pressure_1_Pa", 5.0, 500.0),
    ("psi", "pressure_1_Pa", 1.0, 6894.757293168361),
    ("in", "stroke_m", 2.0, 0.0508),
    ("um", "stroke_m", 7.0, 7e-6),
    ("lbf", "force_N", 1.0, 4.4482216152605),
    ("mV", "command_V", 250.0, 0.25),
    ("mm/s", "rod_velocity_m_per_s", 12.0, 0.012),
])
def test_unit_factors(unit, column, value, si):
    # One rounding in the factor and one in the product: 2 ulp.
    assert value * UNITS[unit][1] == pytest.approx(si, rel=4.5e-16)
    assert UNITS[unit][0] == column_unit(column)


def test_mapping_from_dict_and_toml(tmp_path):
    toml = tmp_path / "stand2.toml"
    toml.write_text('delimiter = ";"\ndecimal = ","\ncomment = "#"\nskip_rows = 2\n'
                    '[columns]\n"t [ms]" = ["time_s", "ms"]\n'
                    '"p_A [bar]" = { name = "pressure_1_Pa", unit = "bar" }\n'
                    '"pos [mm]" = ["stroke_m", "mm"]\n"F [kN]" = ["force_N", "kN"]\n',
                    encoding="utf-8")
    mapping = ColumnMapping.from_toml(toml)
    assert mapping.entries == _mapping().entries
    assert ColumnMapping.from_dict(mapping.to_dict()) == mapping
    assert read_stand_csv(_write(tmp_path / "f.csv", FOREIGN), mapping=mapping).n_samples == 4


@pytest.mark.parametrize("changes, expected", [
    ({"columns": {"t": ("time_s", "ms"), "p": ("pressure_1_Pa", "bars")}},
     "mapping columns['p']: unknown unit 'bars' (known: s, ms, us,"),
    ({"columns": {"t": ("time_s", "ms"), "p": ("pressure_1_Pa", "mm")}},
     "mapping columns['p']: unit 'mm' converts to m, but column 'pressure_1_Pa' is in Pa"),
    ({"columns": {"t": ("time_s", "ms"), "p": ("pressure", "bar")}},
     "mapping columns['p']: tlw column 'pressure': expected a name"),
    ({"columns": {"p": ("pressure_1_Pa", "bar")}},
     "mapping: no time column; give time_column or map a column to 'time_s'"),
    ({"columns": {"t": ("time_s", "ms"), "p": ("force_N", "N"), "q": ("force_N", "kN")}},
     "mapping columns['q']: column 'force_N' is already mapped from 'p'"),
    ({"time_column": "time"},
     "mapping time_column: 'time' given, but 't [ms]' is already mapped to 'time_s'"),
    ({"columns": {"p": ("force_N", "N")}, "time_unit": "ms"},
     "mapping time_unit: 'ms' given without time_column"),
    ({"delimiter": ";;"}, "mapping delimiter: expected one character, got ';;'"),
    ({"decimal": ";"}, "mapping decimal: expected '.' or ',', got ';'"),
    ({"delimiter": ","}, "mapping decimal: ',' is also the delimiter"),
    ({"skip_rows": -1}, "mapping skip_rows: expected a non-negative integer, got -1"),
    ({"encoding": "klingon"}, "mapping encoding: expected a text encoding"),
])
def test_mapping_errors(changes, expected):
    with pytest.raises(StandDataError) as info:
        _mapping(**changes)
    assert str(info.value).startswith(expected)


def test_mapping_from_dict_errors():
    with pytest.raises(StandDataError, match=r"mapping: unknown key\(s\) 'delim' \(allowed: "):
        ColumnMapping.from_dict({"columns": {"t": ["time_s", "s"]}, "delim": ";"})
    with pytest.raises(StandDataError, match="mapping: missing key 'columns'"):
        ColumnMapping.from_dict({})
    with pytest.raises(StandDataError, match=r"expected keys 'name' and 'unit', got \['nom'"):
        ColumnMapping.from_dict({"columns": {"t": {"nom": "time_s", "unit": "s"}}})


def test_column_unit():
    assert column_unit("time_s") == "s"
    assert column_unit("rod_velocity_m_per_s") == "m/s"
    assert column_unit("torque_N_m") == "N m"
    with pytest.raises(StandDataError, match="column 'velocity': expected a name"):
        column_unit("velocity")


def test_public_names():
    assert set(standdata.__all__) <= set(dir(standdata))
    assert isinstance(STANDARD_COLUMNS, FrozenMapping)


def test_windows_line_ends(tmp_path, data):
    path = write_stand_csv(tmp_path / "run.csv", data)
    crlf = tmp_path / "crlf.csv"
    crlf.write_bytes(path.read_bytes().replace(b"\n", b"\r\n"))
    assert read_stand_csv(crlf) == data


def test_the_example_in_data_readme_reads(tmp_path):
    readme = Path(__file__).resolve().parents[1] / "data" / "README.md"
    text = readme.read_text(encoding="utf-8")
    example = text.split("```text\n", 1)[1].split("```", 1)[0]
    path = tmp_path / "example.csv"
    path.write_text(example, encoding="utf-8")
    data = read_stand_csv(path)
    assert data.columns == tuple(STANDARD_COLUMNS) and data.n_samples == 2
