"""Names moved out of ``pendulab.sensing.speed`` and ``pendulab.sensing.augmented`` still
work there for one release: the old name is the new object, with a DeprecationWarning
naming the new place; a name neither module ever had is still an AttributeError."""

from __future__ import annotations

import pytest
from pendulab.sensing import augmented, augmented_emulators, speed, speed_evaluation


@pytest.mark.parametrize(
    ("old_module", "new_module", "name"),
    [
        (speed, speed_evaluation, "evaluate"),
        (speed, speed_evaluation, "RELATIVE_ERROR_FLOOR"),
        (augmented, augmented_emulators, "emulator_for"),
        (augmented, augmented_emulators, "AugmentedFurutaEmulator"),
    ],
)
def test_an_old_name_is_the_new_object_with_a_warning(
    old_module: object, new_module: object, name: str
) -> None:
    old_place = f"{old_module.__name__}.{name}"
    new_place = f"{new_module.__name__}.{name}"
    with pytest.warns(DeprecationWarning) as caught:
        found = getattr(old_module, name)
    assert found is getattr(new_module, name)
    said = [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)]
    assert any(old_place in text and f"is now {new_place};" in text for text in said), said


def test_the_warning_points_at_the_caller() -> None:
    with pytest.warns(DeprecationWarning) as caught:
        speed.simulate  # noqa: B018
    assert caught[0].filename == __file__


@pytest.mark.parametrize("module", [speed, augmented])
def test_an_unknown_name_raises_attribute_error(module: object) -> None:
    with pytest.raises(AttributeError, match=f"module '{module.__name__}' has no attribute"):
        module.no_such_name  # noqa: B018


def test_the_moved_names_left_the_old_modules() -> None:
    """Only the deprecation hook answers for them: not in the old namespace or ``__all__``."""
    for name in ("thesis_speed_profile", "calibrate_window_table", "CALIBRATION_WINDOWS"):
        assert name not in vars(speed)
    for name in ("AugmentedFurutaEmulator", "AugmentedHBridgeEmulator", "emulator_for"):
        assert name not in vars(augmented)
        assert name not in augmented.__all__
