"""The diagnosis's choices among its candidates (``result.choose_winner`` in a pass,
``iterate.best_over_the_whole_run`` among a later pass's contenders refitted together),
on candidates made by hand: no fit, no run.

The numbers are those of a Furuta run with 0.02 N m of friction at the arm and a 20 ms
delay (``bench/diagnose_accuracy.py``, seed 4036), first pass: the delay, fitted with
``Ku``, left 6.69 of held-out residual energy and was refused only because ``Ku``
refitted alone left 4.07; the stiction, which moves no nominal parameter, was confirmed
with 56.9 and named.
"""

from __future__ import annotations

from pendulab.identify.diagnose.candidates import Candidate
from pendulab.identify.diagnose.data import Settings
from pendulab.identify.diagnose.iterate import best_over_the_whole_run
from pendulab.identify.diagnose.result import choose_winner
from pendulab.plant.effects import (
    ActuationDelay,
    CoulombFriction,
    GainNonlinearity,
    InertiaMismatch,
    InputDeadband,
    Stiction,
    ViscousDamping,
)

REFERENCE = {"heldout_rss": 157.7, "noise_energy": 0.059}


def candidate(effect, bic: float, heldout: float, *, confirmed: bool, moved=None) -> Candidate:
    gain = 1.0 - heldout / REFERENCE["heldout_rss"]
    removed = (REFERENCE["heldout_rss"] - heldout) / REFERENCE["noise_energy"]
    return Candidate(
        effect, 1, 1.0, 1000, bic, bic, bic + 100.0, heldout, gain, removed, confirmed, 10,
        0.0, 0.1, moved or {},
    )  # fmt: skip


def test_a_coupled_candidate_refused_only_over_its_moved_gain_overrules_a_far_worse_winner():
    delay = candidate(
        ActuationDelay("amplifier", 0.014), -4067.7, 6.69, confirmed=False,
        moved={"Ku": (7.97e-4, 6.6e-4)},
    )  # fmt: skip
    stiction = candidate(Stiction("arm", 0.027, 1.0), -2562.6, 56.9, confirmed=True)
    ranked = [delay, stiction]
    named = choose_winner(ranked, REFERENCE, Settings())
    assert named is not None and named.effect == delay.effect and named.confirmed
    assert ranked[0] is named  # the table shows it confirmed
    assert not delay.confirmed  # the original is left as it was


def test_the_winner_stands_when_the_refused_one_is_not_better_by_the_confirmations_share():
    # A run whose only error is the viscous coefficient: the inertia fitted with c_p is
    # refused against c_p alone, and its held-out residual is about the damping's.
    inertia = candidate(
        InertiaMismatch("pendulum", -1e-9), -515.0, 0.80, confirmed=False,
        moved={"c_p": (1.3e-4, 4.0e-4)},
    )  # fmt: skip
    viscous = candidate(ViscousDamping("pendulum bearing", 2.7e-4), -500.0, 0.82, confirmed=True)
    assert choose_winner([inertia, viscous], REFERENCE, Settings()) is viscous


def test_nothing_confirmed_stays_none():
    delay = candidate(
        ActuationDelay("amplifier", 0.014), -4067.7, 6.69, confirmed=False,
        moved={"Ku": (7.97e-4, 6.6e-4)},
    )  # fmt: skip
    assert choose_winner([delay], REFERENCE, Settings()) is None


def test_a_refused_candidate_that_fails_against_the_nominal_model_does_not_overrule():
    # Better than the winner on the held-out part, but it does not clear the noise
    # margin against the nominal model, so it was never a candidate to name.
    tiny = {"heldout_rss": 1.0, "noise_energy": 0.5}
    delay = Candidate(
        ActuationDelay("amplifier", 0.01), 1, 1.0, 1000, -50.0, -50.0, -40.0, 0.55, 0.45, 0.9,
        False, 10, 0.0, 0.1, {"Ku": (7.97e-4, 7.5e-4)},
    )  # fmt: skip
    stiction = Candidate(
        Stiction("arm", 0.02, 0.5), 2, 1.0, 1000, -30.0, -30.0, -20.0, 0.7, 0.3, 0.6,
        True, 10, 0.0, 0.1, {},
    )  # fmt: skip
    assert choose_winner([delay, stiction], tiny, Settings()) is stiction


def joint(effect, train: float, heldout: float) -> Candidate:
    """A later pass's contender refitted with the effects before it (hand-made)."""
    return Candidate(
        effect, 2, train, 1000, -900.0, -900.0, -800.0, heldout, 0.5, 50.0, True, 10,
        0.0, 0.1, {},
    )  # fmt: skip


def test_fitted_together_the_whole_run_chooses_not_the_held_out_part_alone():
    # Run 6018 (arm friction and a 20 ms delay), second pass, each refitted with the
    # delay: the gain non-linearity at its bound leaves the least held-out residual, and
    # nearly twice the friction's on the fitting part.
    friction = joint(CoulombFriction("arm", 0.018), 0.473, 0.562)
    nonlinear = joint(GainNonlinearity("amplifier", 2.0), 0.881, 0.462)
    deadband = joint(InputDeadband("amplifier", 128.0), 0.704, 0.470)
    stiction = joint(Stiction("arm", 0.008, 0.47), 0.636, 0.811)
    assert best_over_the_whole_run([nonlinear, deadband, friction, stiction]) is friction


def test_fitted_together_close_fits_are_told_apart_by_the_held_out_part():
    # Tuning run 36: the dead band's fit of the fitting part a shade better, the
    # friction's held-out residual clearly less.
    friction = joint(CoulombFriction("arm", 0.02), 10.10, 6.1)
    deadband = joint(InputDeadband("amplifier", 90.0), 10.00, 6.7)
    assert best_over_the_whole_run([deadband, friction]) is friction
    assert best_over_the_whole_run([]) is None
