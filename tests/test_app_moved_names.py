"""The launcher's restart policy and status lines moved to :mod:`pendulab.app.supervision`.

Their old names on :mod:`pendulab.app.launcher` keep working for one release, with a
:class:`DeprecationWarning` that says where the name went; what never was a name there
still fails as it always did.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
from pendulab.app import launcher, supervision


def test_a_moved_name_read_from_the_launcher_warns_and_names_its_new_place() -> None:
    # format_dropped is not one the launcher imports for itself, so reading it from the
    # launcher goes through the module's __getattr__.
    assert "format_dropped" not in vars(launcher)
    with pytest.warns(DeprecationWarning) as caught:
        old = launcher.format_dropped
    assert old is supervision.format_dropped
    (warning,) = caught
    assert str(warning.message) == (
        "pendulab.app.launcher.format_dropped is now pendulab.app.supervision.format_dropped; "
        "the old name goes in the next release"
    )
    # stacklevel=2: the warning points at the line that read the old name.
    assert warning.filename == __file__


def test_the_names_the_launcher_uses_itself_are_the_moved_objects() -> None:
    assert launcher.RestartPolicy is supervision.RestartPolicy
    assert launcher.ServiceRecord is supervision.ServiceRecord


def test_an_unknown_name_of_the_launcher_raises_attribute_error() -> None:
    with pytest.raises(
        AttributeError,
        match=re.escape("module 'pendulab.app.launcher' has no attribute 'no_such_name'"),
    ):
        _ = launcher.no_such_name  # type: ignore[attr-defined]
    # A private helper that moved is not kept under its old name.
    with pytest.raises(AttributeError):
        _ = launcher._health_parts  # type: ignore[attr-defined]


def test_the_supervision_core_imports_neither_the_launcher_nor_zenoh_nor_processes() -> None:
    tree = ast.parse(Path(supervision.__file__).read_text(encoding="utf-8"))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module or "")
            imported |= {f"{node.module}.{alias.name}" for alias in node.names}
    assert not {"pendulab.app.launcher", "zenoh", "subprocess"} & imported
    assert not any(name.startswith(("zenoh", "pendulab.app.launcher")) for name in imported)
