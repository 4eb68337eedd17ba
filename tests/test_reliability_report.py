"""docs/reliability.md is rendered from records, never typed: the renderer and the file."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path
from typing import Any

import pytest
import reliability

ROOT = Path(__file__).resolve().parents[1]


def report_module() -> Any:
    """bench/reliability_report.py as a module."""
    spec = importlib.util.spec_from_file_location(
        "reliability_report", ROOT / "bench" / "reliability_report.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ROW = {
    "what": "a thing | with a bar",
    "how_often": "3 times",
    "outcome": "refused",
    "safe_state": "never left it",
    "recovery": "none needed",
    "source": "tests/test_x.py",
}


def test_records_render_into_one_table_in_a_fixed_order(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PENDULAB_RELIABILITY_DIR", str(tmp_path / "records"))
    reliability.record("zeta", [dict(ROW, what="last")])
    reliability.record("secure-profile", [dict(ROW, what="secure")])
    reliability.record("message-decoders", [ROW])
    report = report_module()
    text = report.render(report.load_records(tmp_path / "records"))
    rows = [line for line in text.splitlines() if line.startswith("| ") and "---" not in line]
    assert rows[0].startswith("| fault or bad input |")
    assert [r.split(" | ")[0] for r in rows[1:]] == [
        "| a thing \\| with a bar",
        "| secure",
        "| last",
    ]
    out = tmp_path / "reliability.md"
    records = ["--records", str(tmp_path / "records"), "--out", str(out)]
    assert report.main([*records, "--check"]) == 1  # not written yet
    assert report.main(records) == 0
    assert report.main([*records, "--check"]) == 0
    reliability.record("zeta", [dict(ROW, outcome="changed")])
    assert report.main([*records, "--check"]) == 1


def test_a_row_without_a_field_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PENDULAB_RELIABILITY_DIR", str(tmp_path))
    with pytest.raises(ValueError, match="lacks"):
        reliability.record("x", [dict(ROW, outcome="")])
    (tmp_path / "bad.json").write_text('{"rows": [{"what": "x"}]}')
    report = report_module()
    assert report.main(["--records", str(tmp_path), "--out", str(tmp_path / "o.md")]) == 2


def test_the_committed_table_is_generated_and_names_real_sources() -> None:
    text = (ROOT / "docs" / "reliability.md").read_text(encoding="utf-8")
    assert text.startswith(report_module().HEADER)
    sources = re.findall(r"\| ((?:tests|bench)/[\w./]+)[^|]*\|$", text, flags=re.M)
    assert sources, "the table has no rows"
    for source in sources:
        assert (ROOT / source.split("::")[0]).is_file(), source
