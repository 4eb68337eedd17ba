"""The candidate-effect library: each effect enters the model where it should, the
augmented models agree with the nominal emulators when nothing is switched on, and
augmented parameter files round-trip."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from pendulab.app.cli import main
from pendulab.identify.simulate import record_run
from pendulab.plant import furuta, hbridge, params, pendulum
from pendulab.plant.params import ParameterError
from pendulab.sensing import augmented as augment
from pendulab.sensing.augmented import (
    ActuationDelay,
    AugmentedModel,
    Backlash,
    CoulombFriction,
    GainNonlinearity,
    InertiaMismatch,
    InputDeadband,
    InputSaturation,
    Stiction,
    ViscousDamping,
)
from pendulab.sensing.augmented_emulators import (
    AugmentedFurutaEmulator,
    AugmentedHBridgeEmulator,
    emulator_for,
)
from pendulab.sensing.emulator import (
    FurutaEmulator,
    HBridgeEmulator,
    HBridgeRig,
    furuta_mass_matrix,
)
from scipy.integrate import solve_ivp

SETS = {"pendulum": "pendulum-thesis", "furuta": "furuta-thesis", "hbridge": "hbridge-physical"}


def nominal(rig: str) -> AugmentedModel:
    return AugmentedModel(rig, params.load(SETS[rig]))


def random_commands(rig: str, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if rig == "furuta":
        return np.repeat(rng.uniform(-2500, 2500, (n // 20 + 1, 1)), 20, axis=0)[:n]
    return np.repeat(rng.uniform(-4, 4, (n // 50 + 1, 2)), 50, axis=0)[:n]


# ------------------------------------------------------------------------- the library


def test_library_has_the_nine_effects_each_with_units_and_ranges() -> None:
    assert set(augment.EFFECTS) == {
        "coulomb_friction",
        "stiction",
        "viscous_damping",
        "input_deadband",
        "backlash",
        "actuation_delay",
        "input_saturation",
        "gain_nonlinearity",
        "inertia_mismatch",
    }
    seen = set()
    for rig in augment.RIGS:
        p = params.load(SETS[rig])
        for row in augment.library_table(rig, p):
            seen.add(row["effect"])
            for spec in row["parameters"].values():
                low, high = spec["range"]
                assert math.isfinite(low) and math.isfinite(high) and low < high
                assert spec["unit"]
    assert seen == set(augment.EFFECTS)
    # Input effects need an input: the free-swinging pendulum has none.
    names = {cls.name for cls, _ in augment.candidates("pendulum")}
    assert names == {"coulomb_friction", "stiction", "viscous_damping", "inertia_mismatch"}
    assert CoulombFriction.units("hbridge", "cart X") == {"F_c": "N"}
    assert CoulombFriction.units("furuta", "arm") == {"F_c": "N m"}
    assert InputDeadband.units("furuta", "amplifier") == {"d": "counts"}
    assert InputDeadband.units("hbridge", "motors") == {"d": "V"}


# ------------------------------------------------------------------------- no effect


def test_nominal_furuta_model_is_the_emulator() -> None:
    p = params.load("furuta-thesis")
    x0 = np.array([0.0, 0.4, 0.0, 0.0])
    u = random_commands("furuta", 200, 1)
    emu = FurutaEmulator(p, state=x0)
    states = [x0] + [emu.step(c[0]) and emu.state.copy() for c in u]
    t = emu.control_period * np.arange(len(u) + 1)
    sim = AugmentedModel("furuta", p).simulate(t, np.vstack([[0.0], u]), x0, nsub=emu._nsub)
    np.testing.assert_allclose(sim, np.array(states), atol=1e-9)
    aug = AugmentedFurutaEmulator(p, state=x0)
    for c in u:
        aug.step(c[0])
    np.testing.assert_allclose(aug.state, states[-1], atol=1e-9)


def test_nominal_hbridge_model_is_the_emulator() -> None:
    p = params.load("hbridge-physical")
    z0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.3])
    v = random_commands("hbridge", 300, 2)
    emu = HBridgeEmulator(p, state=z0)
    states = [z0] + [emu.step(c) and emu.state.copy() for c in v]
    t = emu.control_period * np.arange(len(v) + 1)
    sim = AugmentedModel("hbridge", p).simulate(t, np.vstack([[0.0, 0.0], v]), z0, nsub=emu._nsub)
    np.testing.assert_allclose(sim, np.array(states), atol=1e-10)
    aug = AugmentedHBridgeEmulator(p, state=z0)
    frames = [aug.step(c) for c in v]
    np.testing.assert_allclose(aug.state, states[-1], atol=1e-6)
    assert frames[-1].counts.shape == (3, 20)


def test_nominal_pendulum_model_agrees_with_an_adaptive_solver() -> None:
    p = params.load("pendulum-thesis")
    t = np.linspace(0.0, 3.0, 601)
    sim = AugmentedModel("pendulum", p).simulate(t, np.zeros((t.size, 0)), [1.0, 0.0])
    ref = solve_ivp(
        lambda _, x: pendulum.dynamics(x, 0.0, p),
        (0, 3),
        [1.0, 0.0],
        t_eval=t,
        rtol=1e-11,
        atol=1e-12,
    )
    np.testing.assert_allclose(sim, ref.y.T, atol=1e-7)


# ------------------------------------------------------------------------- joint forces


def _mass_matrix(rig: str, p, x: np.ndarray) -> np.ndarray:
    if rig == "pendulum":
        return np.array([[p.J_p]])
    if rig == "furuta":
        return furuta_mass_matrix(p, x[1])
    d = hbridge.derived(p)
    mc = p.m_p * p.l_p * math.cos(x[5])
    return np.array([[d.M_xeq, 0.0, mc], [0.0, d.M_yeq, 0.0], [mc, 0.0, d.J_eq]])


@pytest.mark.parametrize("rig", augment.RIGS)
def test_joint_forces_act_through_the_inverse_inertia(rig: str) -> None:
    rng = np.random.default_rng(3)
    model = nominal(rig)
    x = rng.normal(size=model.n_states) * 0.5
    u = np.zeros((1, len(model.plant.deadband)))
    base = model.derivatives(x, u)[0]
    speeds = [x[i] for i in augment.JOINT_SPEED_STATE[rig]]
    M = _mass_matrix(rig, model.params, x)
    for j, joint in enumerate(augment.JOINTS[rig]):
        F, c = 0.01, 0.002
        eps = augment.SIGN_SPEED_LINEAR if joint.startswith("cart") else augment.SIGN_SPEED_ROTARY
        Q = np.zeros(len(speeds))
        Q[j] = -F * math.tanh(speeds[j] / eps) - c * speeds[j]
        effects = (CoulombFriction(joint, F), ViscousDamping(joint, c))
        got = AugmentedModel(rig, model.params, effects).derivatives(x, u)[0] - base
        expected = np.linalg.solve(M, Q)
        idx = list(augment.JOINT_SPEED_STATE[rig])
        np.testing.assert_allclose(got[idx], expected, rtol=1e-9, atol=1e-12)
        others = [i for i in range(model.n_states) if i not in idx]
        np.testing.assert_allclose(got[others], 0.0, atol=1e-12)


def test_stiction_fades_with_speed_to_the_sliding_level() -> None:
    p = params.load("pendulum-thesis")
    plain = AugmentedModel("pendulum", p, (CoulombFriction("pendulum bearing", 1e-3),))
    sticky = plain.with_effect(Stiction("pendulum bearing", 3e-3, 0.2))
    for speed, extra in ((0.1, 3e-3 * math.exp(-0.25)), (2.0, 3e-3 * math.exp(-100.0))):
        x = np.array([[0.0, speed]])
        torque = (sticky.derivatives(x, None) - plain.derivatives(x, None))[0, 1] * p.J_p
        assert torque == pytest.approx(-extra * math.tanh(speed / augment.SIGN_SPEED_ROTARY))


def test_stiff_friction_is_resolved_near_rest() -> None:
    # A friction that sticks the pendulum: the fine steps near rest make the answer
    # independent of the step.
    effects = (CoulombFriction("pendulum bearing", 2e-3), Stiction("pendulum bearing", 1e-2, 0.2))
    model = AugmentedModel("pendulum", params.load("pendulum-thesis"), effects)
    t = np.linspace(0.0, 4.0, 2001)
    coarse = model.simulate(t, np.zeros((t.size, 0)), [0.3, 0.0])
    fine = model.simulate(t, np.zeros((t.size, 0)), [0.3, 0.0], nsub=4 * model.substeps(2e-3))
    np.testing.assert_allclose(coarse[:, 0], fine[:, 0], atol=2e-5)
    # Stuck off the vertical at the end: the smoothed sign lets a held joint creep, at
    # about v_eps atanh(load / friction), here below two widths.
    assert abs(fine[-1, 0]) > 0.1
    assert np.max(np.abs(fine[-500:, 1])) < 2 * augment.SIGN_SPEED_ROTARY


@pytest.mark.parametrize(
    ("rig", "effect", "parameter", "change"),
    [
        ("pendulum", ViscousDamping("pendulum bearing", 3e-4), "c_p", 3e-4),
        ("furuta", ViscousDamping("arm", 2e-3), "C0", 2e-3),
        ("furuta", ViscousDamping("pendulum bearing", 1e-5), "C1", 1e-5),
        ("hbridge", ViscousDamping("cart X", 5.0), "c_x", 5.0),
        ("hbridge", ViscousDamping("pendulum bearing", 1e-4), "c_p", 1e-4),
        ("pendulum", InertiaMismatch("pendulum", 1e-4), "J_p", 1e-4),
        ("furuta", InertiaMismatch("arm", 5e-4), "J0", 5e-4),
        ("hbridge", InertiaMismatch("cart X", 0.4), "m_x", 0.4),
    ],
)
def test_viscous_and_inertia_effects_are_parameter_changes(
    rig: str, effect, parameter: str, change: float
) -> None:
    p = params.load(SETS[rig])
    changed = dataclasses.replace(p, **{parameter: getattr(p, parameter) + change})
    model = AugmentedModel(rig, p, (effect,))
    folded = augment.fold(model)
    assert folded.effects == () and getattr(folded.params, parameter) == pytest.approx(
        getattr(changed, parameter)
    )
    n = 400
    t = (2e-3 if rig == "pendulum" else 5e-3) * np.arange(n)
    u = np.zeros((n, len(model.plant.deadband)))
    if rig != "pendulum":
        u = np.vstack([u[:1], random_commands(rig, n - 1, 5)])
    x0 = np.zeros(model.n_states)
    x0[1 if rig != "hbridge" else 5] = 0.5
    a = model.simulate(t, u, x0)
    b = AugmentedModel(rig, changed).simulate(t, u, x0)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


# ------------------------------------------------------------------------- inputs


def test_input_maps_dead_band_gain_and_clamp() -> None:
    p = params.load("furuta-thesis")
    u = np.linspace(-3000.0, 3000.0, 61)[:, None]
    band = AugmentedModel("furuta", p, (InputDeadband("amplifier", 500.0),)).input_maps(u)
    np.testing.assert_allclose(band[:, 0], np.sign(u[:, 0]) * np.maximum(np.abs(u[:, 0]) - 500, 0))
    gain = AugmentedModel("furuta", p, (GainNonlinearity("amplifier", 0.5),)).input_maps(u)
    np.testing.assert_allclose(gain[:, 0], u[:, 0] * (1 + 0.5 * np.abs(u[:, 0]) / 7200.0))
    clamp = AugmentedModel("furuta", p, (InputSaturation("amplifier", 1000.0),)).input_maps(u)
    np.testing.assert_allclose(clamp[:, 0], np.clip(u[:, 0], -1000, 1000))
    h = params.load("hbridge-physical")
    v = np.array([[2.0, -3.0], [0.2, 0.1]])
    one = AugmentedModel("hbridge", h, (InputDeadband("motor 2", 0.5),)).input_maps(v)
    np.testing.assert_allclose(one, [[2.0, -2.5], [0.2, 0.0]])


def test_delay_of_whole_periods_shifts_the_commands() -> None:
    p = params.load("furuta-thesis")
    n, dt = 300, 5e-3
    u = np.vstack([[0.0], random_commands("furuta", n - 1, 7)])
    t = dt * np.arange(n)
    x0 = np.array([0.0, 0.2, 0.0, 0.0])
    delayed = AugmentedModel("furuta", p, (ActuationDelay("amplifier", 3 * dt),))
    shifted = np.vstack([np.zeros((3, 1)), u[:-3]])
    np.testing.assert_allclose(
        delayed.simulate(t, u, x0), AugmentedModel("furuta", p).simulate(t, shifted, x0), atol=1e-9
    )


def test_fractional_delay_averages_the_shifted_command() -> None:
    p = params.load("furuta-thesis")
    knots = np.array([0.0, 1.0, 2.0, 3.0])
    u = np.array([[0.0], [0.0], [1.0], [1.0]])  # the step happens at t = 1
    edges = np.array([[1.0, 1.5], [1.0, 1.25], [1.25, 1.5], [1.5, 2.0]])
    model = AugmentedModel("furuta", p, (ActuationDelay("amplifier", 0.25),))
    got = model.effective_inputs(knots, u, edges)[:, 0]
    np.testing.assert_allclose(got, [0.5, 0.0, 1.0, 1.0])


# ------------------------------------------------------------------------- backlash


def test_backlash_encoder_is_dragged_and_stays_in_the_play() -> None:
    p = params.load("furuta-thesis")
    b = 0.05
    emu = AugmentedFurutaEmulator(p, effects=(Backlash("arm gearbox", b),))
    rad = 2 * math.pi / emu.arm_encoder.counts_per_rev
    commands = [2000.0] * 60 + [-2000.0] * 120 + [0.0] * 40
    readings, arm = [], []
    for u in commands:
        frame = emu.step(u)
        readings.append(frame.arm_counts * rad)
        arm.append(emu.state[0])
    readings, arm = np.array(readings), np.array(arm)
    lag = readings - arm
    assert np.all(np.abs(lag) <= b / 2 + 2 * rad)
    # Forward, then back: the encoder trails by half the play each way.
    assert lag[50] == pytest.approx(-b / 2, abs=2 * rad)
    assert lag[170] == pytest.approx(b / 2, abs=2 * rad)
    # Right after the reversal the reading stands still while the arm crosses the play.
    turn = int(np.argmax(arm))
    crossing = np.flatnonzero(arm[turn:] < arm[turn] - b)[0] + turn
    assert np.ptp(readings[turn : crossing - 1]) <= 2 * rad
    assert arm[turn] - arm[crossing - 1] > b / 2


def test_simulated_backlash_matches_the_emulator() -> None:
    p = params.load("furuta-thesis")
    model = AugmentedModel("furuta", p, (Backlash("arm gearbox", 0.03),))
    u = random_commands("furuta", 300, 8)
    emu = AugmentedFurutaEmulator(p, effects=model.effects)
    reading = [0.0]
    for c in u:
        emu.step(c[0])
        reading.append(emu._arm_reading)
    t = 5e-3 * np.arange(len(u) + 1)
    sim = model.measure(model.simulate(t, np.vstack([[0.0], u]), np.zeros(4), nsub=emu._nsub))
    np.testing.assert_allclose(sim[:, 0], reading, atol=1e-9)


def test_hbridge_emulator_with_effects_runs_inside_the_rig() -> None:
    p = params.load("hbridge-physical")
    effects = (Backlash("motor 1 belt", 0.02), CoulombFriction("cart X", 2.0))
    speeds = []
    for emulator in (HBridgeEmulator(p), AugmentedHBridgeEmulator(p, effects=effects)):
        rig = HBridgeRig(emulator)
        for _ in range(100):
            frame, switches = rig.step((1.0, -1.0))  # motors opposed: along X
        speeds.append(rig.emulator.state[0])
        assert switches == (0.0, 0.0)
        assert abs(rig.emulator.state[1]) < 0.1 * abs(rig.emulator.state[0])
        assert frame.counts[0, -1] > 0 > frame.counts[1, -1]
    assert speeds[0] < speeds[1] < 0  # the carriage's friction slows it
    with pytest.raises(ValueError, match="first-order motors only"):
        AugmentedHBridgeEmulator(p, motor_model="second")
    with pytest.raises(ValueError, match="no emulator"):
        emulator_for(nominal("pendulum"))


def test_recorded_runs_are_quantised_by_the_encoders() -> None:
    model = AugmentedModel(
        "furuta", params.load("furuta-thesis"), (InputDeadband("amplifier", 300.0),)
    )
    run = record_run(
        model, [0, 0, 0, 0], period=5e-3, commands=random_commands("furuta", 200, 9), seed=3
    )
    steps = run["alpha"] / (2 * math.pi / 5200)
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    assert run["u"][0] == 0.0 and len(run) == 201
    pend = record_run(nominal("pendulum"), [0.5, 0.0], period=1e-3, n_samples=300, seed=1)
    counts = pend["theta"] / (2 * math.pi / 2000)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)


# ------------------------------------------------------------------------- files


def test_augmented_file_round_trips_and_loads_everywhere(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    p = params.load("furuta-thesis")
    model = AugmentedModel(
        "furuta",
        p,
        (
            InputDeadband("amplifier", 420.0),
            ViscousDamping("pendulum bearing", 2e-5),
            Stiction("arm", 0.03, 0.25),
        ),
    )
    path = augment.write_model(model, tmp_path / "aug.toml", description="test", nominal=p)
    text = path.read_text()
    assert "[[augment]]" in text and "C1 = " in text and "was 1.4053e-05" in text
    loaded = augment.load_model(path)
    assert [e.name for e in loaded.effects] == ["input_deadband", "stiction"]
    t = 5e-3 * np.arange(300)
    u = np.vstack([[0.0], random_commands("furuta", 299, 4)])
    np.testing.assert_allclose(
        loaded.simulate(t, u, [0, 0.3, 0, 0]), model.simulate(t, u, [0, 0.3, 0, 0]), atol=1e-10
    )
    plain = params.load(path)  # tools on the nominal model see the folded parameters
    assert plain.C1 == pytest.approx(p.C1 + 2e-5)
    assert main(["linearize", "--rig", "furuta", "--at", "up", "--params", str(path)]) == 0
    capsys.readouterr()
    child = tmp_path / "child.toml"
    child.write_text(f'rig = "furuta"\nbase = "{path}"\n[parameters]\nJ0 = 4e-3\n')
    inherited = augment.load_model(child)
    assert inherited.params.J0 == 4e-3 and len(inherited.effects) == 2


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ('effect = "magic"\nlocation = "arm"', "'effect' must be one of"),
        ('effect = "stiction"\nF_s = 0.1\nv_s = 0.2', "stiction needs 'location'"),
        (
            'effect = "stiction"\nlocation = "cart X"\nF_s = 0.1\nv_s = 0.2',
            "cannot act at 'cart X'",
        ),
        ('effect = "stiction"\nlocation = "arm"\nF_s = 0.1', "misses 'v_s'"),
        (
            'effect = "backlash"\nlocation = "arm gearbox"\nb = 0.1\nc = 2',
            "unknown parameter(s) 'c'",
        ),
        ('effect = "backlash"\nlocation = "arm gearbox"\nb = "wide"', "b must be a number"),
        ('effect = "input_deadband"\nlocation = "amplifier"\nd = -5.0', "d must be >= 0"),
        ('effect = "inertia_mismatch"\nlocation = "arm"\ndelta = -1.0', "leaves J0 <= 0"),
        # Less viscous damping than the set's is a change the diagnosis may find, but
        # not below none at all (furuta-thesis: C0 = 0.011546).
        ('effect = "viscous_damping"\nlocation = "arm"\nc = -0.02', "leaves C0 < 0"),
    ],
)
def test_bad_augment_tables_name_the_field(
    table: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(f'rig = "furuta"\nbase = "furuta-thesis"\n\n[[augment]]\n{table}\n')
    for loader in (params.load, augment.load_model):
        with pytest.raises(ParameterError) as err:
            loader(path)
        assert message in str(err.value) and "[[augment]] #1" in str(err.value)
    assert main(["linearize", "--rig", "furuta", "--at", "up", "--params", str(path)]) == 2
    assert message in capsys.readouterr().err


def test_same_effect_twice_is_refused() -> None:
    with pytest.raises(ParameterError, match="given twice"):
        AugmentedModel("pendulum", params.load("pendulum-thesis")).with_effect(
            CoulombFriction("pendulum bearing", 1e-3)
        ).with_effect(CoulombFriction("pendulum bearing", 2e-3))


def test_models_carry_the_set_unchanged() -> None:
    p = params.load("furuta-thesis")
    assert furuta.torque_per_count(AugmentedModel("furuta", p).plant.params) == (
        furuta.torque_per_count(p)
    )
