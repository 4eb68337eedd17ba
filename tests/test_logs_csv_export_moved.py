"""The CSV export moved from :mod:`pendulab.logs.runlog` to :mod:`pendulab.logs.csv_export`:
the old names still work for one release, with a DeprecationWarning naming the new place."""

from __future__ import annotations

import pytest
from pendulab.logs import csv_export, runlog


@pytest.mark.parametrize(
    "name",
    [
        "export_csv",
        "ExportResult",
        "RIG_COLUMNS",
        "HBRIDGE_COUNTS_PER_REV",
        "FURUTA_ARM_COUNTS_PER_REV",
    ],
)
def test_old_name_is_the_new_object_and_warns(name: str) -> None:
    with pytest.warns(DeprecationWarning, match=rf"pendulab\.logs\.csv_export\.{name}\b") as caught:
        old = getattr(runlog, name)
    assert old is getattr(csv_export, name)
    assert f"pendulab.logs.runlog.{name}" in str(caught[0].message)
    assert caught[0].filename == __file__  # stacklevel points at the caller


def test_old_export_csv_attribute() -> None:
    with pytest.warns(DeprecationWarning, match="pendulab.logs.csv_export.export_csv"):
        assert runlog.export_csv is csv_export.export_csv


def test_from_import_of_old_name_warns() -> None:
    with pytest.warns(DeprecationWarning, match="pendulab.logs.csv_export.export_csv"):
        from pendulab.logs.runlog import export_csv
    assert export_csv is csv_export.export_csv


def test_unknown_attribute_raises() -> None:
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        runlog.no_such_name  # noqa: B018
    assert not hasattr(runlog, "_CsvSink")  # private helpers moved without an alias
