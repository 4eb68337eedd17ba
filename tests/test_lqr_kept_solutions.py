"""Riccati solutions kept on disk (:mod:`pendulab.control.lqr`): the same gain as
python-control's, bit for bit; a start with a kept solution does not import
python-control; a kept file that does not check out, or does not read, is solved again.

Every gain here is compared with python-control's ``dlqr`` / ``lqr`` called directly.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pytest
from pendulab.control import furuta, hbridge
from pendulab.control import lqr as design
from pendulab.plant import params
from pendulab.plant.linearize import linearize

HBRIDGE = params.load("hbridge-thesis")
FURUTA = params.load("furuta-thesis")


@pytest.fixture
def kept(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    directory = tmp_path / "lqr"
    monkeypatch.setenv(design.CACHE_ENV, str(directory))
    return directory


def python_control_gain(mode: str, rate_hz: float = 1000.0) -> np.ndarray:
    """The H-bridge gain of :func:`hbridge.design`, from python-control itself."""
    model = linearize(HBRIDGE, {"simple": "down", "inverted": "up"}[mode])
    Ad, Bd = design.discretize(model, 1.0 / rate_hz)
    Q, R = hbridge.published_weights(mode)
    K, _, _ = control.dlqr(Ad, Bd, Q, R)
    return np.asarray(K)


@pytest.mark.parametrize("mode", ["simple", "inverted"])
def test_a_kept_solution_gives_python_controls_gain_bit_for_bit(kept: Path, mode: str) -> None:
    solved = hbridge.design(HBRIDGE, mode).K
    files = sorted(kept.glob("dlqr-*.npz"))
    assert len(files) == 1
    again = hbridge.design(HBRIDGE, mode).K  # from the file
    reference = python_control_gain(mode)
    assert np.array_equal(solved, reference) and np.array_equal(again, reference)
    # Another rate is another equation, and another file.
    hbridge.design(HBRIDGE, mode, rate_hz=500.0)
    assert len(list(kept.glob("dlqr-*.npz"))) == 2


def test_the_continuous_and_digital_furuta_designs_are_kept_too(kept: Path) -> None:
    continuous = furuta.design_lqr(FURUTA).K
    digital = furuta.design_lqr(FURUTA, dt=0.005).K
    assert len(list(kept.glob("lqr-*.npz"))) == 1 and len(list(kept.glob("dlqr-*.npz"))) == 1
    assert np.array_equal(furuta.design_lqr(FURUTA).K, continuous)
    assert np.array_equal(furuta.design_lqr(FURUTA, dt=0.005).K, digital)
    model = linearize(FURUTA, "up")
    K, _, _ = control.lqr(model.A, model.B, furuta.DEFAULT_Q, np.array([[furuta.DEFAULT_R]]))
    assert np.array_equal(continuous, np.asarray(K))


WARM_START = """
import json, sys
from pendulab.control import hbridge
from pendulab.plant import params
from pendulab.plant.linearize import linearize
K = hbridge.design(params.load("hbridge-thesis"), "inverted").K
print(json.dumps({"control_imported": "control" in sys.modules, "K": K.tolist()}))
"""


def start(directory: Path) -> dict:
    """A fresh interpreter that designs the inverted gain, as a controller starts."""
    env = {**os.environ, design.CACHE_ENV: str(directory)}
    done = subprocess.run(
        [sys.executable, "-c", WARM_START], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(done.stdout)


def test_a_start_with_the_solution_kept_does_not_import_python_control(tmp_path: Path) -> None:
    first, second = start(tmp_path), start(tmp_path)
    assert first["control_imported"] is True
    assert second["control_imported"] is False
    assert second["K"] == first["K"] == python_control_gain("inverted").tolist()


def _rewrite(path: Path, **changes: np.ndarray) -> None:
    with np.load(path) as old:
        arrays = {name: old[name] for name in old.files}
    arrays.update(changes)
    with path.open("wb") as f:
        np.savez(f, **arrays)


@pytest.mark.parametrize("tamper", ["gain", "solution", "inputs", "garbage", "empty"])
def test_a_kept_file_that_does_not_check_out_is_solved_again(kept: Path, tamper: str) -> None:
    reference = python_control_gain("inverted")
    hbridge.design(HBRIDGE, "inverted")
    (path,) = kept.glob("dlqr-*.npz")
    with np.load(path) as old:
        K, P, A = old["K"], old["P"], old["A"]
    if tamper == "gain":
        _rewrite(path, K=K * 1.01)
    elif tamper == "solution":
        _rewrite(path, P=P * 1.01)
    elif tamper == "inputs":  # a solution of another equation under this one's name
        _rewrite(path, A=A + 1e-9)
    elif tamper == "garbage":
        path.write_bytes(b"PK\x03\x04 not an archive")
    else:
        path.write_bytes(b"")
    assert np.array_equal(hbridge.design(HBRIDGE, "inverted").K, reference)
    # And written anew: the next design reads the right one.
    with np.load(path) as new:
        assert np.array_equal(new["K"], reference)


def test_no_directory_or_an_unwritable_one_still_designs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    reference = python_control_gain("simple")
    monkeypatch.setenv(design.CACHE_ENV, "")
    assert design.cache_directory() is None
    assert np.array_equal(hbridge.design(HBRIDGE, "simple").K, reference)
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    monkeypatch.setenv(design.CACHE_ENV, str(blocker / "lqr"))
    assert np.array_equal(hbridge.design(HBRIDGE, "simple").K, reference)
    assert blocker.read_text() == "not a directory"


def test_the_default_directory_is_the_users_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(design.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", "/somewhere/cache")
    assert design.cache_directory() == Path("/somewhere/cache/pendulab/lqr")


def test_riccati_check_refuses_the_destabilising_solution() -> None:
    # x+ = 2 x + u, Q = R = 1: P^2 - 4 P - 1 = 0. P = 2 + sqrt 5 is the LQR solution
    # (A - B K = 0.38); P = 2 - sqrt 5 solves the same equation and leaves 2.62.
    A, B, Q, R = (np.array([[v]]) for v in (2.0, 1.0, 1.0, 1.0))
    for P, expected in ((2 + math.sqrt(5), None), (2 - math.sqrt(5), "closed loop not stable")):
        Pm = np.array([[P]])
        K = np.linalg.solve(R + B.T @ Pm @ B, B.T @ Pm @ A)
        assert design.riccati_check("dlqr", A, B, Q, R, K, Pm) == expected
    Pm = np.array([[2 + math.sqrt(5)]])
    K = np.linalg.solve(R + B.T @ Pm @ B, B.T @ Pm @ A)
    assert design.riccati_check("dlqr", A, B, Q, R, K, Pm * 1.001) == "Riccati residual"
    assert design.riccati_check("dlqr", A, B, Q, R, K * 1.001, Pm) == "gain"
    assert design.riccati_check("dlqr", A, B, Q, R, K, np.full((1, 1), np.nan)) == "not finite"
