"""The soak: ten minutes at 1 kHz in real time with the logger and one dashboard client.

Run: ``.venv/bin/python bench/soak.py [--seconds 600] [--browser] [--seed 1]``

Starts the H-bridge rig's six services as separate processes on loopback Zenoh, in real
time at 1 kHz (``tests/harness.py``): the logger first, so that it hears the first
tick, then acquisition, estimator, supervisor and controller, then the dashboard
service; with ``--browser`` also one headless Chromium page on the dashboard (Debian's
``chromium`` driven by Playwright, as ``bench/dashboard_load.py`` does; at 1 kHz on a
two-core machine the page may take minutes to load, which is waited for before the soak
starts). The rig is pre-zeroed and kept in ``servo`` for ``--seconds``: a new seeded
set-point every 4 s and a tap on the pendulum every 8 s (``tests/soak.py``).

Each service's resident memory is sampled once a second; at the end the acquisition is
halted, the log left to catch up, the run stopped and its MCAP files read back. Printed:
per service, the memory at the start, after the ``--warmup`` and at the end (medians of
``--window`` seconds), the growth and the least-squares slope; the sequence gaps per
(key, source); ticks published and logged; missed ticks (loop overruns, late commands,
tick numbers a stage skipped); the lag from each publisher to the logger; the loop
latency the acquisition reports in its health. Exit status 1 if a check fails (a
service exited, a sequence gap, a published tick missing from the log, memory growth
beyond ``--bound-mib``); timing figures are reported, never checked. The figures go to
``artifacts/reliability/<--name>.json`` (``tests/reliability.py``).

The machine is shared: other work's load shows in the timing figures (the load average
is printed with them), less in the memory figures.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import reliability  # noqa: E402
import soak  # noqa: E402
from harness import CHROMIUM, CHROMIUM_FLAGS, free_port  # noqa: E402

RATE_HZ = 1000.0
#: Largest growth of a service's resident memory after the warm-up [MiB]. Over the nine
#: minutes between the windows of a 600 s soak, a leak of 30 bytes a tick exceeds it.
#: Measured in two soaks on the shared two-core machine: +0.4 to +7.4 MiB for services
#: whose bounded buffers did not overflow; +9.9 and +19.5 MiB for the logger, whose
#: 50 000-sample backlog filled (a failure reported on its own, as lost messages).
BOUND_MIB = 16.0


def open_page(stack: contextlib.ExitStack, port: int) -> tuple[Any, float]:
    """One headless Chromium page on the dashboard, loaded; and the seconds it took."""
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        raise SystemExit(f"{CHROMIUM} missing: deploy/setup.sh installs Debian's chromium")
    pw = stack.enter_context(sync_playwright())
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
    stack.callback(browser.close)
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    # Under a real-time policy the 1 kHz services come first: on a two-core machine the
    # browser may take minutes to load the page.
    page.set_default_timeout(600_000)
    started = time.monotonic()
    page.goto(f"http://127.0.0.1:{port}/")
    page.get_by_role("button", name="EMERGENCY STOP").wait_for()
    return page, time.monotonic() - started


def page_text(page: Any) -> str | None:
    """The page's text now, ``None`` if it does not answer within a minute."""
    try:
        return str(page.inner_text("body", timeout=60_000))
    except Exception:  # a page that no longer answers is the answer
        return None


def main(argv: list[str] | None = None) -> int:
    """Run the soak; exit status 1 if any check failed."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="length of the soak")
    ap.add_argument("--browser", action="store_true", help="one headless Chromium page too")
    ap.add_argument("--seed", type=int, default=1, help="seed of the set-points")
    ap.add_argument("--warmup", type=float, default=60.0, help="start-up excluded [s]")
    ap.add_argument("--window", type=float, default=30.0, help="median windows [s]")
    ap.add_argument("--bound-mib", type=float, default=BOUND_MIB, help="memory growth bound")
    ap.add_argument("--rotate-mb", type=float, default=256.0, help="logger file size limit")
    ap.add_argument("--name", default="soak-bench", help="record name")
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="pendulab-soak-"))
    port = free_port()
    load_before = os.getloadavg()
    loads: list[float] = []
    page: Any = None
    page_load_s: float | None = None
    #: The page is read once a minute during the soak: answers, answers showing servo, and
    #: the mode line it showed each time.
    page_reads: dict[str, Any] = {"tried": 0, "answered": 0, "servo": 0, "mode_lines": []}

    def progress(elapsed: float, done: soak.Exercise) -> None:
        latest = {name: h for _, name, h in done.health[-len(soak.SERVICES) :]}
        acquisition = latest.get("acquisition")
        tick = acquisition.info.get("tick", -1) if acquisition else -1
        loads.append(os.getloadavg()[0])
        said = ""
        if page is not None and len(loads) % 6 == 1:
            text = page_text(page)
            page_reads["tried"] += 1
            page_reads["answered"] += text is not None
            page_reads["servo"] += bool(text and re.search(r"Mode:\s*servo", text))
            found = re.search(r"Mode:[^\n]*", text or "")
            page_reads["mode_lines"].append(found.group(0) if found else None)
            said = f", page {'answers' if text is not None else 'SILENT'}"
        print(
            f"  {elapsed:5.0f} s: tick {tick:.0f}, {len(done.faults)} trips, "
            f"load {loads[-1]:.1f}{said}",
            flush=True,
        )

    with (
        soak.soak_rig(tmp, RATE_HZ, dashboard_port=port, rotate_mb=args.rotate_mb) as rig,
        contextlib.ExitStack() as stack,
    ):
        rig.start("logger", timeout=300)
        rig.start("acquisition", "estimator", "supervisor", "controller", timeout=300)
        rig.start("dashboard", timeout=300)
        if args.browser:
            page, page_load_s = open_page(stack, port)
            print(f"browser page loaded in {page_load_s:.0f} s", flush=True)
        soak.enter_servo(rig)
        print(f"soaking for {args.seconds:g} s in {tmp}", flush=True)
        run = soak.run_soak(
            rig,
            args.seconds,
            rate_hz=RATE_HZ,
            warmup=args.warmup,
            window=args.window,
            seed=args.seed,
            browser=args.browser,
            progress=progress,
        )
    print("reading the log back", flush=True)
    result = soak.read_back(run)
    failed = soak.failures(result, args.bound_mib)
    if args.browser and page_reads["answered"] < page_reads["tried"]:
        failed.append(
            f"the browser page answered {page_reads['answered']} of {page_reads['tried']} reads"
        )

    source = f"bench/soak.py --seconds {args.seconds:g}" + (" --browser" * args.browser)
    extra_figures = soak.record_extra(result, args.bound_mib)
    extra_figures["failures"] = failed
    load_after = os.getloadavg()
    load_during = [min(loads), sum(loads) / len(loads), max(loads)] if loads else []
    out = reliability.record(
        args.name,
        soak.reliability_rows(result, source, args.bound_mib),
        **extra_figures,
        page_load_s=page_load_s,
        page_reads=page_reads,
        load_average={
            "before": [round(x, 2) for x in load_before],
            "during_1min_min_mean_max": [round(x, 2) for x in load_during],
            "after": [round(x, 2) for x in load_after],
        },
    )
    print()
    print(soak.figures_table(result))
    if page_load_s is not None:
        print(
            f"browser page: loaded in {page_load_s:.0f} s; read {page_reads['tried']} times "
            f"during the soak, answered {page_reads['answered']}, showed servo "
            f"{page_reads['servo']} (not when the rig had just tripped): "
            + "; ".join(str(line) for line in page_reads["mode_lines"])
        )
    print(
        f"load average (1, 5, 15 min) before {', '.join(f'{x:.1f}' for x in load_before)}, "
        f"after {', '.join(f'{x:.1f}' for x in load_after)}"
        + (
            f"; 1 min during the soak {load_during[0]:.1f} to {load_during[2]:.1f}, "
            f"mean {load_during[1]:.1f} (two cores)"
            if load_during
            else ""
        )
    )
    print(f"written {out}")
    if failed:
        print("FAILED:\n  " + "\n  ".join(failed))
        return 1
    print("all checks passed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
