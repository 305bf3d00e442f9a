"""rfgun import-csv: round trip through a CSV with mixed units, and every bad-row case by line number."""
import numpy as np
import pytest

from rfgun_ros.cli import main
from rfgun_ros.errors import BagError, ConfigError
from rfgun_ros.estimation.csv_import import parse_map, read_csv
from rfgun_ros.estimation.dataset import load_bag
from rfgun_ros.estimation.generate import GenerationSpec, generate

pytest.importorskip("rclpy.serialization")

HEADER = "time [ms],TGUN [K],T1 [degC],T2 [degC],T3 [degC],T4 [degC],TCW [degC],SP [degC],VALVE [%],HEATER [1]," \
         "PUMP [%],PFOR [kW]"
MAP = ["time=time", "TGUN=t_g", "T1=t_1", "T2=t_2", "T3=t_3", "T4=t_4", "TCW=t_cw", "SP=setpoint", "VALVE=valve",
       "HEATER=heater", "PUMP=pump", "PFOR=forward_power"]


def _write_csv(path, ds, rows=None):
    s = ds.signals
    # actuator columns are readbacks: row k holds the positions applied over [t_k-1, t_k)
    act = np.column_stack([s["valve"], s["heater"], s["pump"]])
    rb = np.vstack([act[:1], act[:-1]])
    lines = [HEADER]
    for k in range(ds.n):
        lines.append(",".join(repr(float(v)) for v in (
            1e3 * ds.t_s[k], s["t_g"][k] + 273.15, s["t_1"][k], s["t_2"][k], s["t_3"][k], s["t_4"][k],
            s["t_cw"][k], s["setpoint"][k], 100 * rb[k, 0], rb[k, 1], 100 * rb[k, 2], 1e-3 * s["forward_power"][k])))
    if rows:
        for i, text in rows.items():
            lines[i - 1] = text          # i = 1-based line number
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def data():
    ds, _ = generate(GenerationSpec("csv", 1300.0, seed=5))
    return ds


def test_csv_round_trip(tmp_path, data, capsys):
    csv_path = tmp_path / "a.csv"
    _write_csv(csv_path, data)
    bag = tmp_path / "a.mcap"
    assert main(["import-csv", str(csv_path), *sum((["--map", m] for m in MAP), []), "-o", str(bag)]) == 0
    back = load_bag(bag)
    assert back.n == data.n
    for k in ("t_g", "t_1", "t_2", "t_3", "t_4", "t_cw", "setpoint", "forward_power"):
        assert np.allclose(back[k], data[k], rtol=0, atol=1e-9), k
    for k in ("valve", "heater", "pump"):         # shifted back to [t_k, t_k+1); the last row is held
        assert np.allclose(back[k][:-1], data[k][:-1], rtol=0, atol=1e-12), k
    assert back.variance["t_g"] == pytest.approx(1e-6)
    assert np.allclose(back.t_s, data.t_s)


@pytest.mark.parametrize("line,text,message", [
    (5, "0.004,abc", "line 5: 2 fields, the header has 12"),
    (6, None, "line 6: column 'TGUN [K]' = 'abc' is not a finite number"),
    (7, None, "line 7: time 3 s does not increase"),
    (8, None, "line 8: gap of 3 s after line 7"),
])
def test_each_bad_row_is_reported_with_its_line(tmp_path, data, line, text, message):
    csv_path = tmp_path / "bad.csv"
    lines = {}
    _write_csv(csv_path, data)
    rows = csv_path.read_text().splitlines()
    fields = rows[line - 1].split(",")
    if text is not None:
        lines[line] = text
    elif "finite" in message:
        fields[1] = "abc"
        lines[line] = ",".join(fields)
    elif "increase" in message:
        fields[0] = "3000.0"                       # line 7 is t = 5 s; back to 3 s
        lines[line] = ",".join(fields)
    else:                                          # drop line 8: the step 7 -> 8 becomes 3 s ... via time shift
        for i in range(line, len(rows) + 1):
            f = rows[i - 1].split(",")
            f[0] = repr(float(f[0]) + 2000.0)
            lines[i] = ",".join(f)
    _write_csv(csv_path, data, lines)
    with pytest.raises(BagError) as exc:
        read_csv(csv_path, parse_map(MAP))
    assert message in str(exc.value)
    assert "1 bad row(s)" in str(exc.value)


def test_all_bad_rows_listed_at_once(tmp_path, data, capsys):
    csv_path = tmp_path / "bad.csv"
    _write_csv(csv_path, data, {3: "x", 10: "0.009,abc"})
    rc = main(["import-csv", str(csv_path), *sum((["--map", m] for m in MAP), []), "-o", str(tmp_path / "b.mcap")])
    err = capsys.readouterr().err
    assert rc == 2 and "2 bad row(s)" in err and "line 3:" in err and "line 10:" in err
    assert not (tmp_path / "b.mcap").exists()


def test_units_and_mapping_errors(tmp_path, data):
    csv_path = tmp_path / "u.csv"
    _write_csv(csv_path, data)
    text = csv_path.read_text()
    with pytest.raises(ConfigError, match="no column mapped to pump"):
        read_csv(csv_path, parse_map([m for m in MAP if not m.startswith("PUMP")]))
    csv_path.write_text(text.replace("PFOR [kW]", "PFOR [hp]"))
    with pytest.raises(ConfigError, match="unit 'hp'"):
        read_csv(csv_path, parse_map(MAP))
    csv_path.write_text(text.replace("PFOR [kW]", "PFOR"))
    with pytest.raises(ConfigError, match="states no unit"):
        read_csv(csv_path, parse_map(MAP))
    with pytest.raises(ConfigError, match="unknown signal"):
        parse_map(["PFOR=power"])


def test_peak_power_is_converted_by_eq_36(tmp_path, data):
    from rfgun_ros.model.parameters import load_nominal
    nom = load_nominal()
    csv_path = tmp_path / "p.csv"
    _write_csv(csv_path, data)
    got = read_csv(csv_path, parse_map([m.replace("forward_power", "forward_power_peak") for m in MAP]))
    # the column holds the average in kW; read as peak it is scaled by tau f_rep
    assert np.allclose(got.signals["forward_power"], data["forward_power"] * nom.rf_flattop_s * nom.rf_repetition_Hz)
