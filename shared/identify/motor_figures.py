"""The figures of the motor-driver identification, seed 000 sec. 4.4.

:func:`motor_figures` draws, from a :class:`pendulab.identify.motor.MotorIdentification`,
the DC voltage-speed curve, the step fits, one harmonic segment and the Bode plots, as
``(caption, figure)`` pairs for :func:`pendulab.identify.report.write_html_report`.
matplotlib is imported only when the figures are drawn.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pendulab.identify.motor import MotorIdentification, motor_response

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def motor_figures(
    result: MotorIdentification, *, motor: int | None = None
) -> list[tuple[str, Figure]]:
    """The figures of sec. 4.4: DC curve, step fits, a harmonic segment, Bode plots.

    Returns ``(caption, figure)`` pairs for :func:`pendulab.identify.report.write_html_report`;
    matplotlib is imported here only.
    """
    from pendulab.identify.report import new_figure

    label = f"motor {motor}" if motor else "motor"
    figs: list[tuple[str, Figure]] = []

    fig, ax = new_figure(width=6.4, height=4.2)
    dc = result.dc
    ax.errorbar(dc.speed, dc.voltage, xerr=dc.speed_sigma, fmt="o", color="k", label="plateaus")
    w = np.linspace(dc.speed.min(), dc.speed.max(), 2)
    ax.plot(w, dc.k_e * w, "r-", label=f"$V = k_e\\Omega$, $k_e$ = {dc.k_e:.4g} V s/rad")
    ax.set_xlabel("steady speed [rad/s]")
    ax.set_ylabel("voltage [V]")
    ax.set_title(f"DC voltage-speed curve, {label} (eq. 4.42, Fig. 4.4.3)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    figs.append((f"DC voltage-speed curve of {label}: plateau speeds and eq. 4.42's line", fig))

    if result.steps:
        fig, axes = new_figure(1, 2, width=9.0, height=3.8)
        for ax, kind in zip(axes, ("position", "speed"), strict=True):
            first = next((s for s in result.steps if s.kind == kind), None)
            if first is None:
                continue
            p = first.prototype
            ax.plot(first.tau * 1e3, first.data, "k.", ms=3, label="measured")
            ax.plot(first.tau * 1e3, first.model, "r-", label="prototype fit")
            ax.set_xlabel("time from step [ms]")
            ax.set_ylabel("angle [rad]" if kind == "position" else "speed [rad/s]")
            eq = "4.48" if kind == "position" else "4.46"
            ax.set_title(
                f"{kind} step, eq. {eq}: $\\zeta$={p.zeta:.3f}, $\\omega_n$={p.omega_n:.4g}"
            )
            ax.grid(True, alpha=0.3)
            ax.legend()
        fig.suptitle(f"Step responses, {label} (Fig. 4.4.5-4.4.10)")
        figs.append((f"First reversal step of {label} fitted with eq. 4.48 and eq. 4.46", fig))

    example = min(result.harmonics, key=lambda h: abs(h.omega - 70.0))
    fig, (ax, ax_v) = new_figure(1, 2, width=9.0, height=3.8)
    tt = example.t - example.t[0]
    ax.plot(tt, example.speed, color="0.6", lw=0.8, label="speed (central difference)")
    ax.plot(tt, example.filtered, "b-", lw=1.2, label="band-passed")
    A, phi = example.speed_fit
    ax.plot(
        tt,
        A * np.sin(example.omega * example.t + phi) + example.speed.mean(),
        "r--",
        label="eq. 4.50 fit",
    )
    shown = min(tt[-1], 3 * 2 * math.pi / example.omega)  # three periods
    ax.set_xlim(0, shown)
    ax.set_xlabel("time in segment [s]")
    ax.set_ylabel("speed [rad/s]")
    ax.set_title(f"segment at {example.omega:.4g} rad/s (Fig. 4.4.13-4.4.14)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    ax = ax_v
    ax.plot(tt, example.voltage, "k.", ms=2, label="voltage")
    A, phi = example.voltage_fit
    ax.plot(tt, A * np.sin(example.omega * example.t + phi), "r-", label="eq. 4.50 fit")
    ax.set_xlim(0, shown)
    ax.set_xlabel("time in segment [s]")
    ax.set_ylabel("voltage [V]")
    ax.set_title("input (Fig. 4.4.15)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    figs.append(
        (
            f"Harmonic segment nearest 70 rad/s: band-passed speed and eq. 4.50 fits "
            f"(Fig. 4.4.13-4.4.15), {label}",
            fig,
        )
    )

    fig, (mag, ph) = new_figure(2, 1, width=7.0, height=3.2, sharex=True)
    frf = result.frf
    wgrid = np.geomspace(
        min(frf.omega.min(), 1.0), max(frf.omega.max(), 1.5 * result.target.prototype.omega_n), 400
    )
    mag.errorbar(
        frf.omega, 20 * np.log10(np.abs(frf.response)),
        yerr=20 / np.log(10) * frf.sigma_rel, fmt="ko", ms=4, label="measured (eq. 4.49-4.50)",
    )  # fmt: skip
    ph.plot(frf.omega, np.degrees(np.unwrap(np.angle(frf.response))), "ko", ms=4)
    styles = {"position": "g:", "speed": "m-.", "frequency": "b--"}
    for method, p in result.methods.items():
        H = p.response(wgrid)
        mag.plot(wgrid, 20 * np.log10(np.abs(H)), styles[method], label=f"{method} prototype")
        ph.plot(wgrid, np.degrees(np.unwrap(np.angle(H))), styles[method])
    H = motor_response(result.fit.params, wgrid)
    mag.plot(
        wgrid, 20 * np.log10(np.abs(H)), "r-", lw=1.5, label="fitted R, L, beta, k_t (eq. 4.39)"
    )
    ph.plot(wgrid, np.degrees(np.unwrap(np.angle(H))), "r-", lw=1.5)
    mag.set_xscale("log")
    mag.set_ylabel("|Omega/V| [dB rad/s/V]")
    ph.set_ylabel("phase [deg]")
    ph.set_xlabel("frequency [rad/s]")
    mag.set_title(f"Transfer function, {label} (Fig. 4.4.18-4.4.24)")
    for a in (mag, ph):
        a.grid(True, which="both", alpha=0.3)
    mag.legend(fontsize=8)
    figs.append(
        (
            f"Frequency response of {label}: measured points, the three prototypes and the "
            "fitted motor parameters (Fig. 4.4.18-4.4.24)",
            fig,
        )
    )
    return figs
