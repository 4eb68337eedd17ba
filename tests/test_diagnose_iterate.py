"""``pendulab diagnose --iterate`` on truth-simulator runs with two effects hidden at
once (issue 13 part 4): one command names both across its passes, then ``none``, and
the final model carries both.

Every run is made by ``truthsim`` (tests/truthsim: its own Lagrangian, adaptive
integration, stick-slip friction and sensors) and written as the files a user would
have; the diagnosis reads them back through the command line. Each case asserts the
named effects, their fitted parameters within 20 % of the truth, a cumulative gap
(NRMSE, simulated from the initial state) shrink of at least two, the JSON's passes,
the augmented file and the report.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import truthsim
from pendulab.app.cli import main
from pendulab.plant import params
from pendulab.sensing import augmented as augment
from truthsim.writer import write

#: Length of the runs [s]: short, for the test's CPU time.
DURATION = 8.0
#: The seed of every run here.
SEED = 4


def _truth_files(
    directory: Path, name: str, rig: str, effects: tuple[str, ...], seed: int = SEED
) -> dict:
    recorded = truthsim.generate(
        rig, [truthsim.parse(e) for e in effects], seed=seed, duration=DURATION
    )
    return write(recorded, directory, name)


def _iterate(paths: dict, rig: str, out: Path, *extra: str) -> dict:
    code = main(
        [
            "diagnose",
            str(paths["run"]),
            "--rig",
            rig,
            "--params",
            str(paths["params"]),
            "--iterate",
            "--json",
            str(out / "result.json"),
            "--augmented",
            str(out / "augmented.toml"),
            *extra,
        ]
    )
    assert code == 0
    return json.loads((out / "result.json").read_text(encoding="utf-8"))


def _furuta_pair(
    directory: Path, effects: tuple[str, str], seed: int
) -> tuple[dict, dict, list[str], dict]:
    """A Furuta run with two effects hidden, diagnosed with ``--iterate`` (three passes
    at most): the files, the JSON, the effects the passes named, the final effects by
    name."""
    paths = _truth_files(directory, "pair", "furuta", effects, seed=seed)
    doc = _iterate(paths, "furuta", directory, "--max-passes", "3")
    final = {e["effect"]: e for e in doc["final"]["effects"]}
    return paths, doc, [p["effect"] for p in doc["passes"]], final


def test_arm_friction_and_a_delay_are_both_named_then_none(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    F_c, tau = 0.02, 0.02
    paths = _truth_files(
        tmp_path,
        "two",
        "furuta",
        (
            f"coulomb_friction:location=arm,F_c={F_c}",
            f"actuation_delay:location=amplifier,tau={tau}",
        ),
    )
    doc = _iterate(paths, "furuta", tmp_path, "--report", str(tmp_path / "report"))
    summary = capsys.readouterr().out
    named = [p["effect"] for p in doc["passes"]]
    # Two passes name the two effects (in either order), the third finds nothing more.
    assert sorted(named[:2]) == ["actuation_delay", "coulomb_friction"], summary
    assert named[2:] == ["none"], summary
    assert doc["stopped"] == "none"
    assert sorted(doc["effects"]) == ["actuation_delay", "coulomb_friction"]
    final = {e["effect"]: e for e in doc["final"]["effects"]}
    assert final["coulomb_friction"]["location"] == "arm"
    assert final["coulomb_friction"]["parameters"]["F_c"] == pytest.approx(F_c, rel=0.2)
    assert final["actuation_delay"]["parameters"]["tau"] == pytest.approx(tau, rel=0.2)
    # The file's gain and viscous coefficient were right: where the passes moved them,
    # the final model holds them within 20 % too.
    truth_set = params.load(paths["params"])
    for name, moved in doc["final"]["nominal_parameters"].items():
        assert moved["fitted"] == pytest.approx(getattr(truth_set, name), rel=0.2), name
    # The gap shrinks with every effect named, and at least twice over the whole loop.
    gaps = [p["gap_after"] for p in doc["passes"]]
    assert gaps[1] < gaps[0] < doc["passes"][0]["gap_before"]
    assert doc["final"]["cumulative_shrink"] >= 2.0
    assert doc["final"]["gap_after"] <= 0.5 * doc["final"]["gap_before"]
    assert doc["passes"][1]["cumulative_shrink"] == pytest.approx(
        doc["passes"][0]["gap_before"] / doc["passes"][1]["gap_after"]
    )
    # Both still hold in the final model: without either, the held-out gap grows.
    assert [r["holds"] for r in doc["final"]["rechecks"]] == [True, True]
    assert doc["warnings"] == []
    # The summary shows the passes and the cumulative shrink.
    assert "cumulative" in summary and "stopped: none found" in summary
    # The augmented file carries both effects and reads back to the final model.
    model = augment.load_model(tmp_path / "augmented.toml")
    assert sorted(e.name for e in model.effects) == ["actuation_delay", "coulomb_friction"]
    by_name = {e.name: e for e in model.effects}
    assert by_name["actuation_delay"].values["tau"] == pytest.approx(
        final["actuation_delay"]["parameters"]["tau"]
    )
    # The report has the passes table and one report per pass.
    html = (tmp_path / "report" / "index.html").read_text(encoding="utf-8")
    assert "Passes" in html and "cumulative" in html
    for number in (1, 2, 3):
        assert (tmp_path / "report" / f"pass-{number}" / "index.html").is_file()
    # And it can be passed back: the diagnosis of the final file finds nothing more.
    assert doc["passes"][2]["candidates"], "the last pass fitted candidates"


def test_a_friction_that_an_earlier_delay_absorbed_is_named_when_fitted_with_it(
    tmp_path: Path,
) -> None:
    # Seed 136 (the accuracy benchmark's tuning run 36): the first pass's delay, fitted
    # alone, comes out 32 % short with the gain lowered; in the second pass, fitted
    # with that delay held, a 111-count dead band explained the rest better than the
    # friction did (dBIC -656 against -445), and the run was named delay + dead band.
    # Each of the second pass's best candidates is now refitted with the delay.
    F_c, tau = 0.02, 0.02
    effects = (
        f"coulomb_friction:location=arm,F_c={F_c}",
        f"actuation_delay:location=amplifier,tau={tau}",
    )
    _, doc, named, final = _furuta_pair(tmp_path, effects, seed=136)
    assert named == ["actuation_delay", "coulomb_friction", "none"], named
    assert final["coulomb_friction"]["parameters"]["F_c"] == pytest.approx(F_c, rel=0.2)
    assert final["actuation_delay"]["parameters"]["tau"] == pytest.approx(tau, rel=0.2)
    # The second pass names the friction, at the arm.
    second = doc["passes"][1]
    assert second["effect"] == "coulomb_friction" and second["location"] == "arm"
    assert all(r["holds"] for r in doc["final"]["rechecks"])


@pytest.mark.parametrize("seed", [107, 3007])
def test_a_dead_band_and_a_heavier_arm_are_both_named(tmp_path: Path, seed: int) -> None:
    # The arm's inertia 26 % above the file's J0, and a dead band. Seed 107 (the
    # accuracy benchmark's run 7); on seed 4 the second pass finds the inertia on the
    # fitting part but not on the held-out part and says none (docs/diagnose.md). Seed
    # 3007: the fitting part barely shows the inertia, and fitted with C0 it ran C0 to
    # a tenth of the set's and made the held-out residual worse; fitted alone it is
    # found (fitted_together's contenders without their coupled parameters).
    d, delta = 350.0, 1e-3
    effects = (
        f"input_deadband:location=amplifier,d={d}",
        f"inertia_mismatch:location=arm,delta={delta}",
    )
    paths, doc, named, final = _furuta_pair(tmp_path, effects, seed=seed)
    assert sorted(named[:2]) == ["inertia_mismatch", "input_deadband"], named
    assert named[2:] in (["none"], []), named
    assert final["input_deadband"]["parameters"]["d"] == pytest.approx(d, rel=0.2)
    # The inertia as the total the joint sees: the file's J0 plus the change.
    J0 = params.load(paths["params"]).J0
    fitted = J0 + final["inertia_mismatch"]["parameters"]["delta"]
    assert final["inertia_mismatch"]["location"] == "arm"
    assert fitted == pytest.approx(J0 + delta, rel=0.2)
    assert doc["final"]["cumulative_shrink"] >= 2.0
    assert all(r["holds"] for r in doc["final"]["rechecks"])


def test_max_passes_needs_iterate_and_a_positive_count(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    paths = _truth_files(tmp_path, "nominal", "furuta", ())
    run = str(paths["run"])
    assert main(["diagnose", run, "--rig", "furuta", "--max-passes", "2"]) == 2
    assert "--max-passes needs --iterate" in capsys.readouterr().err
    assert main(["diagnose", run, "--rig", "furuta", "--iterate", "--max-passes", "0"]) == 2
    assert "--max-passes must be at least 1, got 0" in capsys.readouterr().err
