"""``pendulab identify``: the procedures as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pendulab.app.cli import main
from pendulab.identify.furuta import emulate_free_swing
from pendulab.identify.pendulum import emulate_free_swings
from pendulab.logs import runs
from pendulab.plant import params

ROOT = Path(__file__).resolve().parents[1]


def run_cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_building_the_command_line_loads_no_procedure() -> None:
    code = (
        "import sys; from pendulab.app.cli import build_parser; build_parser(); "
        "print(sorted(m for m in ('scipy', 'matplotlib', 'numba', 'control', "
        "'pendulab.identify.motor') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"


def test_emulated_damping_writes_json_and_a_report(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out_json = tmp_path / "damping.json"
    report = tmp_path / "report"
    code, out, err = run_cli(
        capsys,
        "identify", "damping", "--emulate", "--quick",
        "--json", str(out_json), "--report", str(report),
    )  # fmt: skip
    assert code == 0, err
    doc = json.loads(out_json.read_text())
    c_p = doc["estimates"]["c_p"]
    truth = params.load("pendulum-thesis").c_p
    assert c_p["value"] == pytest.approx(truth, rel=0.02)
    assert c_p["sigma"] > 0 and c_p["unit"] == "N m s/rad"
    assert doc["truth"]["c_p"] == truth
    assert doc["estimates"]["J_p"]["sigma"] is None  # held, not estimated
    assert doc["source"] == "emulated" and doc["params"] == "pendulum-thesis"
    # Progress on stderr, the table on stdout.
    assert "swing 3/3" in err and "c_p" in out
    html = (report / "index.html").read_text()
    assert "Estimates" in html and "Against the seed" in html
    pngs = sorted(report.glob("figure-*.png"))
    assert len(pngs) == 3
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


def test_damping_from_a_recorded_csv(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    p = params.load("pendulum-thesis")
    rec = emulate_free_swings(p, release_deg=(20.0, 40.0), swing_time=5.0)
    path = runs.write_csv(runs.from_arrays("pendulum", rec.t, theta=rec.theta), tmp_path / "p.csv")
    code, out, err = run_cli(capsys, "identify", "damping", "--run", str(path), "--json", "-")
    assert code == 0, err
    doc = json.loads(out[out.index("{") :])
    assert doc["estimates"]["c_p"]["value"] == pytest.approx(p.c_p, rel=0.02)
    assert doc["source"] == [str(path)] and doc["truth"] == {}


def test_furuta_ekf_from_two_recorded_csvs(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    p = params.load("furuta-table33")
    paths = []
    for i, b0 in enumerate((1.09, -1.09)):
        r = emulate_free_swing(p, b0, duration=8.0, seed=30 + i)
        run = runs.from_arrays("furuta", r.t, u=r.u, alpha=r.alpha, beta=r.beta)
        paths.append(str(runs.write_csv(run, tmp_path / f"swing{i}.csv")))
    out_json = tmp_path / "ekf.json"
    code, _, err = run_cli(
        capsys,
        "identify",
        "furuta-ekf",
        "--run",
        paths[0],
        "--run",
        paths[1],
        "--json",
        str(out_json),
    )
    assert code == 0, err
    est = json.loads(out_json.read_text())["estimates"]
    assert est["Kf1"]["value"] == pytest.approx(p.Kf1, rel=0.05)
    assert est["C1"]["value"] == pytest.approx(p.C1, rel=0.3)
    assert "run2.C1" in est


def test_a_csv_without_its_column_is_one_error_naming_it(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = tmp_path / "bad.csv"
    path.write_text("t,angle\n0,0\n0.001,0\n0.002,0\n")
    code, out, err = run_cli(capsys, "identify", "damping", "--run", str(path))
    assert code == 2
    assert err.startswith("pendulab: error:") and "'theta'" in err
    assert len(err.strip().splitlines()) == 1 and out == ""


def test_a_run_the_procedure_cannot_use_is_named(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    t = np.arange(500) * 5e-3
    run = runs.from_arrays("furuta", t, u=np.zeros_like(t), alpha=np.zeros_like(t), beta=0 * t)
    path = runs.write_csv(run, tmp_path / "still.csv")
    code, _, err = run_cli(capsys, "identify", "furuta-pulse", "--run", str(path))
    assert code == 2
    assert "pendulab: error: identify furuta-pulse:" in err and "column 'u'" in err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["motor", "--emulate", "--anchor", "R"], "--anchor takes NAME=VALUE"),
        (["motor", "--emulate", "--anchor", "beta=1e-5", "--quick"], "anchor must be R, L or k_t"),
        (["furuta-ekf", "--emulate", "--guess", "J0=1"], "the EKF estimates C1, Kf1"),
        (["furuta-pulse", "--emulate", "--guess", "J0"], "--guess takes NAME=VALUE"),
        (["damping", "--emulate", "--window", "20,5"], "--window needs 0 < LOW < HIGH"),
        (["damping", "--emulate", "--params", "furuta-thesis"], "not 'pendulum'"),
    ],
)
def test_bad_arguments_are_one_line_and_status_2(
    capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    code, _, err = run_cli(capsys, "identify", *args)
    assert code == 2
    assert message in err
    assert err.strip().splitlines()[-1].startswith("pendulab: error:")


def test_emulate_and_run_exclude_each_other(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["identify", "motor", "--emulate", "--run", "x.csv"])
    assert exc.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["identify", "validate"])
    assert "one of the arguments --emulate --run is required" in capsys.readouterr().err


def test_motor_from_a_recorded_hbridge_csv(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    from pendulab.identify.motor import MotorParams
    from pendulab.identify.motor_experiment import QUICK_PROTOCOL, emulate_motor_experiment

    truth = MotorParams.from_hbridge(params.load("hbridge-thesis"), 2)
    rec = emulate_motor_experiment(truth, QUICK_PROTOCOL)
    zeros = np.zeros_like(rec.t)
    run = runs.from_arrays(
        "hbridge", rec.t, v1=zeros, v2=rec.v, theta_m1=zeros, theta_m2=rec.theta, theta_p=zeros
    )
    path = runs.write_csv(run, tmp_path / "motor2.csv")
    out_json = tmp_path / "m.json"
    code, _, err = run_cli(
        capsys,
        "identify", "motor", "--run", str(path), "--motor", "2",
        "--anchor", f"R={truth.R}:0.01", "--json", str(out_json),
    )  # fmt: skip
    assert code == 0, err
    est = json.loads(out_json.read_text())["estimates"]
    assert est["L"]["value"] == pytest.approx(truth.L, rel=0.03)
    assert est["k_t"]["value"] == pytest.approx(truth.k_t, rel=0.03)
    assert est["dc.k_e"]["value"] == pytest.approx(truth.k_e, rel=1e-3)


def test_validation_from_a_recorded_hbridge_csv(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    from pendulab.identify.pendulum import emulate_validation_run, zeroing_voltage_sequence

    p = params.load("hbridge-thesis")
    rec = emulate_validation_run(
        p, zeroing_voltage_sequence(leg=0.4, pause=0.2), motor_model="first"
    )
    run = runs.from_arrays(
        "hbridge", rec.t, v1=rec.v[:, 0], v2=rec.v[:, 1],
        theta_m1=rec.theta_m1, theta_m2=rec.theta_m2, theta_p=rec.theta_p,
    )  # fmt: skip
    path = runs.write_csv(run, tmp_path / "zeroing.csv")
    code, out, err = run_cli(capsys, "identify", "validate", "--run", str(path), "--json", "-")
    assert code == 0, err
    est = json.loads(out[out.index("{") :])["estimates"]
    # The record came from first-order motors and the nonlinear pendulum.
    assert est["first/nonlinear.theta_p.fit"]["value"] > 97
    assert (
        est["first/nonlinear.omega_m1.fit"]["value"] > est["second/nonlinear.omega_m1.fit"]["value"]
    )
