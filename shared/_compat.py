"""The flat module names of pendulab 0.1, kept importable for one release.

``import pendulab.bus`` or ``from pendulab.supervisor import Supervisor`` still work:
a finder on ``sys.meta_path`` answers each old name with the module now holding it
(the same module object, so its state is shared) and warns once with a
``DeprecationWarning`` that names the new place. pendulab's own code uses the new
names only (``tests/test_layers.py`` checks it).
"""

from __future__ import annotations

import importlib
import importlib.machinery
import sys
import warnings
from collections.abc import Callable, Mapping
from types import ModuleType
from typing import Any

#: Old module name -> the module that holds it now.
MOVED: dict[str, str] = {
    "pendulab.fileio": "pendulab.common.fileio",
    "pendulab.pendulum": "pendulab.plant.pendulum",
    "pendulab.furuta": "pendulab.plant.furuta",
    "pendulab.hbridge": "pendulab.plant.hbridge",
    "pendulab.params": "pendulab.plant.params",
    "pendulab.linearize": "pendulab.plant.linearize",
    "pendulab.encoders": "pendulab.sensing.encoders",
    "pendulab.speed": "pendulab.sensing.speed",
    "pendulab.emulator": "pendulab.sensing.emulator",
    "pendulab.estimation": "pendulab.sensing.estimation",
    "pendulab.augment": "pendulab.sensing.augmented",  # and identify.simulate: SPLIT
    "pendulab.laws": "pendulab.control.laws",
    "pendulab.lqr": "pendulab.control.lqr",
    "pendulab.closedloop": "pendulab.control.closedloop",
    "pendulab.furuta_control": "pendulab.control.furuta",
    "pendulab.hbridge_control": "pendulab.control.hbridge",
    "pendulab.keys": "pendulab.wire.keys",
    "pendulab.messages": "pendulab.wire.messages",
    "pendulab.bus": "pendulab.wire.bus",
    "pendulab.config": "pendulab.wire.config",
    "pendulab.security": "pendulab.wire.security",
    "pendulab.supervisor": "pendulab.safety.supervisor",
    "pendulab.runlog": "pendulab.logs.runlog",
    "pendulab.runs": "pendulab.logs.runs",
    "pendulab.identify_motor": "pendulab.identify.motor",
    "pendulab.identify_pendulum": "pendulab.identify.pendulum",
    "pendulab.identify_furuta": "pendulab.identify.furuta",
    "pendulab.diagnose": "pendulab.identify.diagnose",
    "pendulab.report": "pendulab.identify.report",
    "pendulab.cli": "pendulab.app.cli",
    "pendulab.launcher": "pendulab.app.launcher",
    "pendulab.demo": "pendulab.app.demo",
    "pendulab.identify_cli": "pendulab.app.identify_cli",
}


#: Old modules whose names now live in several modules, looked up in order. The
#: emulators left ``sensing.augmented`` later, whose own deprecated alias would warn a
#: second time: they are looked up first.
SPLIT: dict[str, tuple[str, ...]] = {
    "pendulab.augment": (
        "pendulab.sensing.augmented_emulators",
        "pendulab.sensing.augmented",
        "pendulab.identify.simulate",
    ),
}


def _split_module(name: str, homes: tuple[str, ...]) -> ModuleType:
    """A module whose attributes come from ``homes``, in order."""
    module = ModuleType(name, f"{name} (moved): the names of {', '.join(homes)}")

    def lookup(attr: str) -> object:
        for home in homes:
            found = importlib.import_module(home)
            if hasattr(found, attr):
                return getattr(found, attr)
        raise AttributeError(f"module {name!r} has no attribute {attr!r}")

    module.__getattr__ = lookup  # type: ignore[method-assign]  (PEP 562)
    return module


class _MovedModules:
    """Answers an old module name with the module that holds it now.

    A finder and loader by its methods (``find_spec``, ``create_module``,
    ``exec_module``), not by ``importlib.abc``'s base classes: that module pulls in
    ``importlib.resources`` and its imports, a tenth of a ``pendulab get``'s start-up.
    """

    def find_spec(
        self, fullname: str, path: object = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        homes = SPLIT.get(spec.name, (MOVED[spec.name],))
        warnings.warn(
            f"{spec.name} is now {' and '.join(homes)}; the old name goes in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        if len(homes) > 1:
            return _split_module(spec.name, homes)
        # The module itself: importlib keeps its own name and spec (it sets only those
        # that are missing), so the old name is one more entry for the same object.
        return importlib.import_module(homes[0])

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run: the module was imported under its new name."""


def moved_names(module: str, moved: Mapping[str, str]) -> Callable[[str], Any]:
    """A module-level ``__getattr__`` (PEP 562) for the names that left ``module``.

    ``moved`` maps each old name to the module that holds it now. Reading one gives the
    object from there and a ``DeprecationWarning`` naming the new place, at the reader's
    line; any other missing name is the usual ``AttributeError``. A split module ends
    with ``__getattr__ = moved_names(__name__, {...})``.
    """

    def __getattr__(name: str) -> Any:  # noqa: N807 - it becomes the module's (PEP 562)
        home = moved.get(name)
        if home is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(home), name)
        warnings.warn(
            f"{module}.{name} is now {home}.{name}; the old name goes in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return value

    return __getattr__


def install() -> None:
    """Put the finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
        sys.meta_path.append(_MovedModules())
