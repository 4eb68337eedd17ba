"""The ``pendulab`` command line.

``pendulab demo`` (the default) runs the headless simulated demo; ``linearize`` and
``lqr`` print the numbers a control engineer wants to check against the seeds;
``params`` lists the shipped parameter sets. Errors in files or arguments print one
line naming the problem and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
from pendulab import params as params_mod
from pendulab.params import ParameterError

RIGS = ("hbridge", "furuta")


def _complex_pairs(values: np.ndarray) -> list[list[float]]:
    return [[float(v.real), float(v.imag)] for v in np.asarray(values, dtype=complex)]


def _format_matrix(name: str, M: np.ndarray) -> str:
    rows = [" ".join(f"{v: .5g}".rjust(12) for v in row) for row in np.atleast_2d(M)]
    return f"{name} =\n" + "\n".join("  " + r for r in rows)


def _format_eigenvalues(name: str, ev: np.ndarray) -> str:
    parts = []
    for v in np.asarray(ev, dtype=complex):
        parts.append(f"{v.real:.6g}" if abs(v.imag) < 1e-9 else f"{v.real:.6g}{v.imag:+.6g}j")
    return f"{name}: " + ", ".join(parts)


def _load_params(rig: str, source: str | None) -> tuple[Any, str]:
    name = source or params_mod.default_set(rig)
    return params_mod.load(name, rig=rig), name


def _parse_diagonal(text: str | None, option: str) -> np.ndarray | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ParameterError(f"{option} must be comma-separated numbers, got {text!r}") from None
    if not all(np.isfinite(values)) or any(v < 0 for v in values):
        raise ParameterError(f"{option} entries must be finite and >= 0, got {text!r}")
    return np.array(values)


def cmd_linearize(args: argparse.Namespace) -> dict[str, Any]:
    """A, B, eigenvalues and controllability rank of a rig at an equilibrium."""
    from pendulab.linearize import linearize

    p, source = _load_params(args.rig, args.params)
    model = linearize(p, args.at)
    return {
        "rig": args.rig,
        "at": args.at,
        "params": source,
        "state_names": list(model.state_names),
        "input_names": list(model.input_names),
        "A": model.A.tolist(),
        "B": model.B.tolist(),
        "eigenvalues": _complex_pairs(model.eigenvalues),
        "controllability_rank": model.controllability_rank,
        "n_states": int(model.A.shape[0]),
    }


def _design(args: argparse.Namespace) -> tuple[Any, Any, str, str]:
    """Design with the seed's weights (or the given ones) on the linearised rig."""
    from pendulab.linearize import linearize
    from pendulab.lqr import lqr, lqrd

    p, source = _load_params(args.rig, args.params)
    if args.rate is not None and not args.rate > 0:
        raise ParameterError(f"--rate must be positive, got {args.rate}")
    if args.rig == "hbridge":
        from pendulab.hbridge_control import published_weights

        mode = "simple" if args.at == "down" else "inverted"
        Q0, R0 = published_weights(mode)
        weights = f"Table {'5.2.2' if mode == 'simple' else '5.2.4'}"
    else:
        from pendulab.furuta_control import DEFAULT_Q, DEFAULT_R

        Q0, R0 = DEFAULT_Q, DEFAULT_R
        weights = "eq. 5.14" + ("" if args.at == "up" else " (designed for upright)")
    model = linearize(p, args.at)
    n, m = model.B.shape
    Q = _parse_diagonal(args.Q, "--Q")
    R = _parse_diagonal(args.R, "--R")
    if Q is not None and Q.size != n:
        raise ParameterError(f"--Q needs {n} entries for the {args.rig} rig, got {Q.size}")
    if R is not None and R.size != m:
        raise ParameterError(f"--R needs {m} entries for the {args.rig} rig, got {R.size}")
    if Q is not None or R is not None:
        weights = "given"
    Qd = Q0 if Q is None else Q
    Rd = R0 if R is None else R
    try:
        design = lqr(model, Qd, Rd) if args.rate is None else lqrd(model, Qd, Rd, 1.0 / args.rate)
    except Exception as exc:  # the Riccati solvers raise several types for bad weights
        raise ParameterError(f"no LQR solution for these weights: {exc}") from None
    return design, model, source, weights


def cmd_lqr(args: argparse.Namespace) -> dict[str, Any]:
    """LQR gain (continuous or digital) and the closed-loop eigenvalues."""
    design, model, source, weights = _design(args)
    return {
        "rig": args.rig,
        "at": args.at,
        "params": source,
        "weights": weights,
        "rate_hz": args.rate,
        "state_names": list(model.state_names),
        "input_names": list(model.input_names),
        "A": model.A.tolist(),
        "B": model.B.tolist(),
        "Q": np.diag(design.Q).tolist(),
        "R": np.diag(design.R).tolist(),
        "K": np.asarray(design.K).tolist(),
        "eigenvalues": _complex_pairs(model.eigenvalues),
        "closed_loop_eigenvalues": _complex_pairs(design.closed_loop_eigenvalues),
        "convention": "u = -K (x - x_ref)",
    }


def _print_text(result: dict[str, Any]) -> None:
    print(f"rig {result['rig']} at {result['at']}, parameters {result['params']}")
    print("states: " + ", ".join(result["state_names"]))
    print("inputs: " + ", ".join(result["input_names"]))
    print(_format_matrix("A", np.array(result["A"])))
    print(_format_matrix("B", np.array(result["B"])))
    ev = np.array([complex(*v) for v in result["eigenvalues"]])
    print(_format_eigenvalues("open-loop eigenvalues", ev))
    if "controllability_rank" in result:
        print(f"controllability rank: {result['controllability_rank']} of {result['n_states']}")
    if "K" in result:
        kind = "continuous" if result["rate_hz"] is None else f"digital at {result['rate_hz']:g} Hz"
        print(f"LQR ({kind}, weights {result['weights']}), {result['convention']}")
        print("Q diag: " + ", ".join(f"{v:g}" for v in result["Q"]))
        print("R diag: " + ", ".join(f"{v:g}" for v in result["R"]))
        print(_format_matrix("K", np.array(result["K"])))
        cl = np.array([complex(*v) for v in result["closed_loop_eigenvalues"]])
        print(_format_eigenvalues("closed-loop eigenvalues", cl))


def cmd_params(args: argparse.Namespace) -> None:
    """List the shipped parameter sets, or show one as a complete parameter file."""
    if args.name is None:
        for name in params_mod.builtin_names():
            print(name)
        return
    print(params_mod.to_toml(params_mod.load(args.name)), end="")


def cmd_demo(args: argparse.Namespace) -> None:
    """Headless simulated demo: H-bridge inverted balance and Furuta swing-up."""
    from pendulab.demo import main as demo_main

    demo_main(json_output=args.json)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``pendulab`` command."""
    parser = argparse.ArgumentParser(
        prog="pendulab", description="Pendulum control test rigs: models, control, operation."
    )
    sub = parser.add_subparsers(dest="command")

    demo = sub.add_parser("demo", help="run the headless simulated demo (default)")
    demo.add_argument("--json", action="store_true", help="print the results as JSON")
    demo.set_defaults(func=cmd_demo)

    for name, helptext in (
        ("linearize", "print A, B, eigenvalues and controllability rank"),
        ("lqr", "print the LQR gain and the closed-loop eigenvalues"),
    ):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--rig", choices=RIGS, required=True)
        p.add_argument("--at", choices=("down", "up"), required=True, help="equilibrium")
        p.add_argument("--params", help="parameter file (TOML) or shipped set name")
        p.add_argument("--json", action="store_true", help="write JSON to stdout")
        if name == "lqr":
            p.add_argument("--rate", type=float, help="control rate [Hz] for a digital design")
            p.add_argument("--Q", help="state weight diagonal, comma-separated")
            p.add_argument("--R", help="input weight diagonal, comma-separated")
        p.set_defaults(func=cmd_linearize if name == "linearize" else cmd_lqr)

    params = sub.add_parser("params", help="list shipped parameter sets or print one")
    params.add_argument("name", nargs="?", help="a shipped set or a parameter file")
    params.set_defaults(func=cmd_params)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pendulab`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["demo", *(argv or [])])
    try:
        result = args.func(args)
    except ParameterError as exc:
        print(f"pendulab: error: {exc}", file=sys.stderr)
        return 2
    if isinstance(result, dict):
        if args.json:
            json.dump(result, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            _print_text(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
