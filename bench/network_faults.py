"""Network faults between the rig's computers, each repeated: time to 0 V, to recover.

Run (as root): ``.venv/bin/python bench/network_faults.py [--repeats 5] [--faults cut,...]``

The rig of tests/test_network_faults.py: the router and the acquisition on a rig
computer, the estimator, the supervisor and the controller on a control computer, each
a network namespace, joined by a veth "cable"; the operator's session on its own link.
With the carriage moving under the cart servo, each fault (a 2 s cut, an 11 s cut
beyond Zenoh's lease, ``tc netem`` delay and loss, a ``tc tbf`` throttle) is put on the
cable and taken off ``--repeats`` times. Each time the actuator must reach 0 V latched,
stay there until the operator's re-arm, and the rig must move again after it without
a service restart. It prints, per fault, the median and largest time from the fault
to 0 V at the actuator and from the cable's return to the services talking again, to
the re-arm accepted and to the servo moving, and writes them for
``docs/reliability.md`` (``artifacts/reliability/<--name>.json``, see
``tests/reliability.py``).

Faults the kernel cannot make (``sch_netem`` missing) are listed as not run, with the
kernel's reason. Exit status 1 if any repetition failed, 2 if no namespaces can be
made here.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import netns  # noqa: E402
import reliability  # noqa: E402
import test_network_faults as faults  # noqa: E402


def spread(values: list[float]) -> str:
    """``median / max`` of times in seconds, in milliseconds."""
    return f"{1e3 * statistics.median(values):.0f} / {1e3 * max(values):.0f} ms"


def summary_row(fault: faults.Fault, outcomes: list[faults.Outcome], source: str) -> dict[str, str]:
    """One reliability row for the repetitions of one fault."""
    by = Counter(o.detected_by for o in outcomes)
    causes = Counter(o.supervisor_fault.split(" for ")[0].split(":")[0] for o in outcomes)
    dropped = Counter(name for o in outcomes for name in o.sessions_dropped)
    sessions = (
        "sessions dropped by the router and re-established by themselves: "
        + ", ".join(f"{name} {n}x" for name, n in sorted(dropped.items()))
        if dropped
        else "every session survived"
    )
    retried = Counter(
        text.rsplit(", '", 1)[-1].split(":")[0].split(" for ")[0]
        for o in outcomes
        for text in o.failed_rearms
    )
    retries = (
        "; re-arms undone by a second trip: " + ", ".join(f"'{c}' {n}x" for c, n in retried.items())
        if retried
        else ""
    )
    return {
        "what": fault.what,
        "how_often": f"{len(outcomes)} times",
        "outcome": (
            "0 V by " + ", ".join(f"{who} {n}x" for who, n in by.items())
            + "; supervisor latched " + ", ".join(f"'{c}' {n}x" for c, n in causes.items())
            + f"; every output 0 V until the re-arm ({sum(o.zero_outputs for o in outcomes)} "
            f"outputs); {sessions}; no service restarted"
        ),
        "safe_state": (
            "0 V latched (median / max) " + spread([o.to_zero for o in outcomes])
            + f" after the fault's command started (it ran up to "
            f"{1e3 * max(o.inject_time for o in outcomes):.0f} ms)"
        ),
        "recovery": (
            f"cable back -> talking {spread([o.to_connected for o in outcomes])}, re-armed "
            f"{spread([o.to_armed for o in outcomes])} "
            f"(re-arms: {max(o.rearms for o in outcomes)} at most{retries}), servo moving "
            f"{spread([o.to_moving for o in outcomes])}"
        ),
        "source": source,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the repetitions; exit status 1 if any failed, 2 if there are no namespaces."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="repetitions of each fault")
    ap.add_argument(
        "--faults",
        default=",".join(f.key for f in faults.FAULTS),
        help=f"comma-separated, of {', '.join(f.key for f in faults.FAULTS)}",
    )
    ap.add_argument("--name", default="network-faults-bench", help="record name")
    args = ap.parse_args(argv)
    chosen = [faults.FAULTS_BY_KEY[key] for key in args.faults.split(",") if key]
    problem = netns.netns_problem()
    if problem:
        print(f"cannot run: network namespaces unavailable: {problem}")
        return 2
    not_run: dict[str, str] = {}
    for fault in chosen:
        refused = netns.qdisc_problem(fault.qdisc) if fault.qdisc is not None else ""
        if refused:
            not_run[fault.key] = refused
    runnable = [f for f in chosen if f.key not in not_run]
    tmp = Path(tempfile.mkdtemp(prefix="network-faults-"))
    print(f"logs in {tmp}")
    for key, reason in not_run.items():
        print(f"{key}: not run: {reason}")
    results: dict[str, list[faults.Outcome]] = {f.key: [] for f in runnable}
    failures: list[dict[str, str]] = []
    rig_starts = 0
    todo = [(fault, repeat) for fault in runnable for repeat in range(1, args.repeats + 1)]
    started = time.perf_counter()
    while todo:
        # A rig that did not come back is set up again (a new network, new processes)
        # for the repetitions left; the failure is kept.
        with netns.Network() as net:
            rig = faults.SplitRig(tmp / f"rig-{rig_starts}", net)
            rig_starts += 1
            try:
                rig.start()
                print(f"rig up after {time.perf_counter() - started:.0f} s; load "
                      f"{os.getloadavg()}")  # fmt: skip
                while todo:
                    fault, repeat = todo.pop(0)
                    try:
                        outcome = faults.measure(rig, fault)
                    except (AssertionError, faults.HostStallError) as exc:
                        failures.append({"fault": fault.key, "repeat": str(repeat),
                                         "error": str(exc)[:800]})  # fmt: skip
                        print(f"{fault.key} #{repeat}: FAILED: {exc}")
                        if isinstance(exc, faults.RecoveryError):
                            break
                        continue
                    results[fault.key].append(outcome)
                    print(f"{fault.key} #{repeat}: 0 V after {1e3 * outcome.to_zero:.0f} ms by "
                          f"{outcome.detected_by}; armed {1e3 * outcome.to_armed:.0f} ms after "
                          f"the cable was back")  # fmt: skip
            finally:
                rig.close()
    elapsed = time.perf_counter() - started
    source = f"bench/network_faults.py --repeats {args.repeats}"
    rows = [
        summary_row(faults.FAULTS_BY_KEY[key], outcomes, f"{source} ({key})")
        for key, outcomes in results.items()
        if outcomes
    ]
    out = reliability.record(
        args.name,
        rows,
        repeats=args.repeats,
        seconds=round(elapsed, 1),
        rate_hz=faults.RATE_HZ,
        watchdog_ms=faults.WATCHDOG_MS,
        load_average=os.getloadavg(),
        figures={key: [vars(o) for o in outcomes] for key, outcomes in results.items()},
        not_run=not_run,
        failures=failures,
        rig_starts=rig_starts,
    )
    print(f"\n{args.repeats} repetitions of each fault in {elapsed:.0f} s; times median / max")
    print(f"{'fault':<9} {'runs':>4} {'to 0 V':>17} {'talking':>17} {'armed':>17} "
          f"{'moving':>17}  0 V by")  # fmt: skip
    for key, outcomes in results.items():
        if not outcomes:
            continue
        by = ", ".join(sorted({o.detected_by for o in outcomes}))
        print(f"{key:<9} {len(outcomes):>4} {spread([o.to_zero for o in outcomes]):>17} "
              f"{spread([o.to_connected for o in outcomes]):>17} "
              f"{spread([o.to_armed for o in outcomes]):>17} "
              f"{spread([o.to_moving for o in outcomes]):>17}  {by}")  # fmt: skip
    for key, reason in not_run.items():
        print(f"{key:<9} not run: {reason}")
    print(f"{len(failures)} failed repetitions")
    print(f"written {out}")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
