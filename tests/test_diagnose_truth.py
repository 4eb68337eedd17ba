"""Diagnosis on runs of the independent truth simulator (tests/truthsim, issue 13): large
and coupled parameter errors, as real parameter files carry them.

Every run here is made by ``truthsim`` (its own Lagrangian, adaptive integration,
stick-slip friction, its own sensors), written as the files a user would have and read
back through ``load_run`` and ``params.load``; nothing comes from pendulab's simulator.
Each case asserts the named effect, the fitted parameter within 20 % of the truth and
the gap (NRMSE, simulated from the initial state) shrunk at least twice.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import truthsim
from pendulab.identify.diagnose import (
    diagnose,
    nrmse,
    potentiometer_path,
    summary_text,
    write_augmented,
    write_report,
)
from pendulab.identify.pendulum import fit_swing
from pendulab.logs.runs import Run, load_run
from pendulab.plant import params
from pendulab.plant.params import ParameterWarning
from pendulab.sensing import augmented as augment
from truthsim import sensors
from truthsim.writer import write

#: Seed 000 Table 4.5.1: the pendulum's mass and length, and the J_p the thesis prints
#: (6.6e-5 kg m^2), which is about ten times below m_p l_p^2 = 6.06e-4.
M_P, L_P, THESIS_J_P = 0.0724, 0.0915, 6.6e-5
#: Length of the runs [s]: short, for the test's CPU time.
DURATION = 8.0


def _set_file(path: Path, rig: str, values: dict[str, float]) -> Path:
    lines = [f'rig = "{rig}"', "", "[parameters]"] + [f"{k} = {v!r}" for k, v in values.items()]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _truth_run(
    directory: Path,
    name: str,
    rig: str,
    effects: tuple[str, ...] = (),
    *,
    nominal: Path | None = None,
    seed: int = 4,
) -> tuple[Run, Path, dict]:
    """A truthsim run written to files and read back as the diagnosis would."""
    recorded = truthsim.generate(
        rig,
        [truthsim.parse(e) for e in effects],
        seed=seed,
        duration=DURATION,
        nominal=str(nominal) if nominal else None,
    )
    paths = write(recorded, directory, name)
    truth = json.loads(paths["truth"].read_text(encoding="utf-8"))
    return load_run(paths["run"], rig), paths["params"], truth


def test_an_inertia_ten_times_the_files_is_found(tmp_path: Path) -> None:
    # The file holds the thesis's printed J_p; the pendulum's is ten times that.
    values = {"m_p": M_P, "l_p": L_P, "J_p": THESIS_J_P, "c_p": 1.3e-4, "g": 9.81}
    file = _set_file(tmp_path / "thesis-jp.toml", "pendulum", values)
    delta = 9.0 * THESIS_J_P
    run, params_file, truth = _truth_run(
        tmp_path,
        "heavy",
        "pendulum",
        (f"inertia_mismatch:location=pendulum,delta={delta!r}",),
        nominal=file,
    )
    true_J = truth["true_parameters"]["J_p"]
    assert true_J == pytest.approx(10.0 * THESIS_J_P)
    with pytest.warns(ParameterWarning, match="J_p"):
        p = params.load(params_file)
    d = diagnose(run, p, params_source=str(params_file))
    assert d.effect == "inertia_mismatch", summary_text(d)
    assert d.winner is not None and d.winner.effect.location == "pendulum"
    fitted_J = p.J_p + d.winner.effect.values["delta"]
    assert fitted_J == pytest.approx(true_J, rel=0.2)
    assert d.augmented.plant.params.J_p == pytest.approx(fitted_J)
    assert nrmse(d.fit_after) <= 0.5 * nrmse(d.fit_before)
    # The damping, fitted with the inertia, stays at the truth's (the file had it right).
    assert d.augmented.params.c_p == pytest.approx(1.3e-4, rel=0.2)


def test_coulomb_friction_behind_a_viscous_fit_is_found_with_the_viscous_moved(
    tmp_path: Path,
) -> None:
    F_c = 1e-3
    run, params_file, truth = _truth_run(
        tmp_path, "dry", "pendulum", (f"coulomb_friction:location=pendulum bearing,F_c={F_c}",)
    )
    true_c = truth["true_parameters"]["c_p"]
    # The user identified the damping first, as pure viscous damping: eq. 4.51 fitted to
    # the swing (`pendulab identify damping`'s viscous fit) takes the Coulomb loss for
    # viscous and gives a c_p several times the truth's.
    truth_set = params.load(params_file)
    viscous = fit_swing(run.t, run.measured[:, 0], truth_set).c_p
    assert viscous > 2.0 * true_c
    fitted_set = dataclasses.replace(truth_set, c_p=viscous)
    d = diagnose(run, fitted_set, params_source="viscous fit")
    assert d.effect == "coulomb_friction", summary_text(d)
    assert d.winner is not None and d.winner.effect.location == "pendulum bearing"
    assert d.winner.effect.values["F_c"] == pytest.approx(F_c, rel=0.2)
    assert nrmse(d.fit_after) <= 0.5 * nrmse(d.fit_before)
    # The viscous coefficient moved back towards the truth's, and every output says so.
    before, after = d.moved["c_p"]
    assert before == viscous
    assert after == pytest.approx(true_c, rel=0.3)
    assert d.augmented.params.c_p == after
    moved = d.as_json()["nominal_parameters"]["c_p"]
    assert moved["nominal"] == viscous and moved["fitted"] == after
    assert moved["unit"] == "N m s/rad"
    assert "c_p" in summary_text(d) and "nominal parameters moved" in summary_text(d)
    written = write_augmented(d, tmp_path / "augmented.toml")
    text = written.read_text(encoding="utf-8")
    assert f"was {viscous!r} in the nominal set" in text
    model = augment.load_model(written)
    assert model.params.c_p == pytest.approx(after)
    assert [e.name for e in model.effects] == ["coulomb_friction"]
    index = write_report(d, tmp_path / "report", written)
    html = index.read_text(encoding="utf-8")
    assert "Nominal parameters fitted with it" in html and f"c_p {viscous:.4g} -&gt;" in html


def test_furuta_arm_coulomb_friction_is_found_with_a_doubled_viscous_coefficient(
    tmp_path: Path,
) -> None:
    # On the Furuta arm, under the doublets: the file's C0 twice the truth's, as a
    # viscous-only identification of a joint with dry friction gives it.
    F_c = 0.02
    run, params_file, truth = _truth_run(
        tmp_path, "arm", "furuta", (f"coulomb_friction:location=arm,F_c={F_c}",)
    )
    true_C0 = truth["true_parameters"]["C0"]
    p = dataclasses.replace(params.load(params_file), C0=2.0 * true_C0)
    d = diagnose(run, p)
    assert d.effect == "coulomb_friction", summary_text(d)
    assert d.winner is not None and d.winner.effect.location == "arm"
    assert d.winner.effect.values["F_c"] == pytest.approx(F_c, rel=0.2)
    assert nrmse(d.fit_after) <= 0.5 * nrmse(d.fit_before)
    assert d.moved["C0"][0] == 2.0 * true_C0
    assert d.moved["C0"][1] == pytest.approx(true_C0, rel=0.2)


@pytest.mark.parametrize("rig", ["pendulum", "furuta"])
def test_a_nominal_truth_run_gives_none(rig: str, tmp_path: Path) -> None:
    run, params_file, _ = _truth_run(tmp_path, "nominal", rig)
    d = diagnose(run, params.load(params_file))
    best = [(c.effect.name, round(c.delta_bic), round(c.heldout_gain, 3)) for c in d.candidates]
    assert d.effect == "none", best
    assert d.moved == {} and d.as_json()["nominal_parameters"] == {}
    assert d.augmented is d.nominal


def test_the_potentiometer_path_restores_whole_turns_and_drops_the_blind_zone() -> None:
    # A pendulum that whirls over its top (through the blind zone at -90 degrees each
    # turn), then swings and turns back inside the zone, at 200 Hz; the readings by the
    # truth simulator's potentiometer, unwrapped as the run-file format has them.
    t = np.arange(0.0, 8.0, 0.005)
    pot = sensors.Potentiometer(np.random.default_rng(11))
    whirl = -8.0 * t  # five turns in 4 s
    # From there a swing whose lower turning point is the zone's centre.
    top = -32.0
    amplitude = math.remainder(top - pot.blind_zone_centre, 2 * math.pi)
    swing = top - amplitude * np.sin(2.0 * math.pi * 0.7 * (t - 4.0))
    beta = np.where(t < 4.0, whirl, swing)
    readings = np.unwrap(pot.read(beta))
    off = np.remainder(beta - pot.blind_zone_centre + math.pi, 2 * math.pi) - math.pi
    in_zone = np.abs(off) < math.radians(10.0)
    assert in_zone[:800].sum() > 30 and in_zone[800:].sum() > 30
    # The plain unwrap is off by whole turns after the zone: what the repair is for.
    assert np.max(np.abs(readings - beta)) > 3.0
    path, real = potentiometer_path(readings)
    assert not real[in_zone].any()
    clear = np.abs(off) > math.radians(20.0)
    assert real[clear].mean() > 0.99
    # Every real reading on the pendulum's path, the turns included (noise 0.2 degrees).
    assert np.max(np.abs(path[real] - beta[real])) < math.radians(1.5)


def test_a_gain_nonlinearity_whose_pendulum_crosses_the_blind_zone_is_named(
    tmp_path: Path,
) -> None:
    # Seed 2014 of bench/diagnose_accuracy.py's gain non-linearity case: in the held-out
    # part the pendulum turns back inside the blind zone, and the unwrapped record gains
    # a turn there. Read as it comes, every candidate (the true one too) left 97 % of the
    # held-out residual and the run came out "none".
    run, params_file, _ = _truth_run(
        tmp_path, "gain", "furuta", ("gain_nonlinearity:location=amplifier,k=1.0",), seed=2014
    )
    d = diagnose(run, params.load(params_file))
    assert d.effect == "gain_nonlinearity", summary_text(d)
    assert d.winner is not None and d.winner.effect.values["k"] == pytest.approx(1.0, rel=0.2)
    assert nrmse(d.fit_after) <= 0.5 * nrmse(d.fit_before)


def test_a_confirmed_candidate_that_widens_the_free_run_gap_is_not_named(tmp_path: Path) -> None:
    # A Furuta run with nothing hidden (seed 9038, the fresh family 9000-9039 of
    # bench/diagnose_accuracy.py): a viscous damping at the arm was confirmed on the
    # held-out windows, each simulated from its measured state, and named, although the
    # run simulated from its initial state drifted further (gap x0.51).
    recorded = truthsim.generate("furuta", [], seed=9038, duration=DURATION)
    paths = write(recorded, tmp_path, "none")
    run, nominal = load_run(paths["run"], "furuta"), params.load(paths["params"])
    d = diagnose(run, nominal, params_source=str(paths["params"]))
    assert d.winner is None and d.effect == "none"
    assert d.refused.startswith("viscous_damping") and "widens the gap" in d.refused
    assert d.fit_after == d.fit_before and d.augmented is d.nominal
    assert d.refused in summary_text(d) and d.as_json()["refused"] == d.refused
    # Without the rule the same candidate is named, and its gap is wider.
    loose = diagnose(run, nominal, require_gap_shrink=False)
    assert loose.winner is not None and loose.winner.effect.name == "viscous_damping"
    assert nrmse(loose.fit_after) >= nrmse(loose.fit_before)
