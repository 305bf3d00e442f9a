"""Identification on synthetic closed-loop data: exact without noise, honest intervals with noise."""
import json
from pathlib import Path

import pytest

from rfgun_ros.cli import main
from rfgun_ros.estimation import componentwise as C
from rfgun_ros.estimation.fit import covered, relative_error
from rfgun_ros.estimation.generate import GenerationSpec, generate, true_params
from rfgun_ros.estimation.overall import identify
from rfgun_ros.model.parameters import PARAMETER_SPECS, load_nominal, load_plant_params

pytest.importorskip("rclpy.serialization")    # generate() runs the node cores; bags need message classes

NOM = load_nominal()
BAGS = Path(__file__).resolve().parents[2] / "bags"


def test_noise_free_data_give_the_true_parameters():
    # 20 min of data and tol 1e-9 reach the truth to ~3e-5 (40 min and 1e-12: the same in 3x the time)
    spec = GenerationSpec("exact", 1200.0, seed=5, noise_std_K=0.0)
    ds, _ = generate(spec)
    truth = true_params(spec)
    res = identify([ds], NOM, step_s=0.5, tol=1e-9)
    final = {}
    for st in res.stages:
        final.update(relative_error(st, truth))
    assert set(final) == set(C.CIRCUIT_PARAMS) | set(C.GUN_PARAMS) | {C.DETUNING_PARAM}
    # every fitted parameter moved from nominal (the mismatch is 3-30 %) to the truth within 1e-3
    assert max(final.values()) < 1e-3, final
    for name in final:
        assert getattr(res.params, name) != getattr(NOM, name)
    # parameters declared not identifiable stay at the start values
    for name in C.FIXED_PARAMS:
        assert getattr(res.params, name) == getattr(NOM, name)


def test_noisy_data_intervals_cover_the_truth():
    """Coverage of the reported 95 % intervals over three seeded 40-min data sets (1 mK noise)."""
    hits, total, missed = 0, 0, []
    for seed in (5, 33, 40):
        spec = GenerationSpec("noisy", 2400.0, seed=seed)
        ds, _ = generate(spec)
        truth = true_params(spec)
        res = identify([ds], NOM, step_s=1.0)
        final = {}
        for st in res.stages:
            final.update(covered(st, truth))
        hits += sum(final.values())
        total += len(final)
        missed += [f"{seed}:{k}" for k, v in final.items() if not v]
        assert res.stages[-1].s2 == pytest.approx(1.0, abs=0.15)     # residuals at the noise level
    rate = hits / total
    print(f"coverage of the 95 % intervals: {hits}/{total} = {rate:.2f}; missed {missed}")
    assert rate >= 0.7


def test_cli_identify_on_the_shipped_bags(tmp_path, capsys):
    out = tmp_path / "ident.yaml"
    mj = tmp_path / "m.json"
    rc = main(["identify", str(BAGS / "ident.mcap"), "--validate", str(BAGS / "validation.mcap"), "-o", str(out),
               "--metrics-json", str(mj), "--overall-step-s", "1.0", "--quiet"])
    assert rc == 0
    params = load_plant_params(out)                   # the format rfgun sim --plant-params reads
    doc = json.loads(mj.read_text())
    for name, row in doc["parameters"].items():
        assert getattr(params, name) == pytest.approx(row["value"], rel=1e-12)
        assert row["unit"] == PARAMETER_SPECS[name].unit
        assert row["ci95"][0] <= row["value"] <= row["ci95"][1]
    val = doc["figures"]["validation"]
    # against the noise-free truth of T_g (synthetic bags carry it) the model fits >= 90 %;
    # against the measured T_g (1 mK noise on a few mK of signal) it reaches the noise limit
    assert val["truth_fit"]["overall"]["fit_percent"] >= 90.0
    assert val["fit"]["overall"]["t_g"]["fit_percent"] >= val["noise_limited_fit"]["t_g"] - 2.0
    for png in doc["plots"]:
        assert Path(png).stat().st_size > 10_000
    assert len(doc["plots"]) == 5
    truth = true_params(GenerationSpec("ident", 1.0, seed=5))
    assert sum(covered_row(row, getattr(truth, n)) for n, row in doc["parameters"].items()) >= 8


def covered_row(row, true_value):
    return row["ci95"][0] <= true_value <= row["ci95"][1]


def test_missing_topic_is_named(tmp_path, capsys):
    from rfgun_ros.bag import BagWriter
    from rfgun_ros import topics as T
    from rfgun_ros.estimation.dataset import _encoder
    path = tmp_path / "only_tg.mcap"
    enc = _encoder("sensor_msgs/msg/Temperature")
    with BagWriter(path) as w:
        w.add_topic(T.SENSOR_TOPICS["t_g"], "sensor_msgs/msg/Temperature")
        for k in range(10):
            w.write_raw(T.SENSOR_TOPICS["t_g"], enc(T.temperature(k * 10**9, 61.35, 0.0, "t_g")), k * 10**9)
    rc = main(["identify", str(path), "-o", str(tmp_path / "x.yaml"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "/rfgun/sensors/t_1" in err and "/rfgun/llrf/forward_power" in err and "Traceback" not in err


def test_too_short_data_is_refused(tmp_path, capsys):
    from rfgun_ros.estimation.dataset import write_bag
    ds, cmd = generate(GenerationSpec("s", 600.0, seed=5))
    write_bag(ds, tmp_path / "short.mcap", valve_command=cmd)
    rc = main(["identify", str(tmp_path / "short.mcap"), "-o", str(tmp_path / "x.yaml"), "--quiet"])
    assert rc == 2
    assert "only 599 s of data" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists()
