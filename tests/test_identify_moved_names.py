"""The names moved out of pendulab.identify.motor still work there for one release."""

from __future__ import annotations

from types import ModuleType

import pytest
from pendulab.identify import motor, motor_experiment, motor_figures


@pytest.mark.parametrize(
    ("name", "home"),
    [
        ("emulate_motor_experiment", motor_experiment),
        ("MotorProtocol", motor_experiment),
        ("motor_figures", motor_figures),
    ],
)
def test_a_moved_name_is_the_new_object_with_a_warning(name: str, home: ModuleType) -> None:
    new_place = f"{home.__name__}.{name}"
    with pytest.warns(DeprecationWarning, match=new_place.replace(".", r"\.")) as caught:
        old = getattr(motor, name)
    assert old is getattr(home, name)
    assert any(f"pendulab.identify.motor.{name}" in str(w.message) for w in caught)


def test_an_unknown_attribute_raises_attribute_error() -> None:
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        motor.no_such_name  # noqa: B018
