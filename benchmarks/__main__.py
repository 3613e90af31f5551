"""Run the benchmarks: `python -m benchmarks [--quick] [--only NAME ...]`.

Prints one table per benchmark on stdout (Markdown), progress on stderr, and writes
`benchmarks/results/<name>.json` (git-ignored) plus `benchmarks/results/summary.md`.
"""

from __future__ import annotations

import argparse
import sys
import time

from . import (
    bench_entities,
    bench_headless,
    bench_pipeline,
    bench_recording,
    bench_studio,
    bench_sweep,
    bench_tune,
)
from .common import RESULTS_DIR, log, machine, write_json

BENCHMARKS = {
    "pipeline": bench_pipeline,
    "entities": bench_entities,
    "headless": bench_headless,
    "studio": bench_studio,
    "sweep": bench_sweep,
    "recording": bench_recording,
    "tune": bench_tune,
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer frames and shorter runs")
    parser.add_argument(
        "--only",
        nargs="+",
        choices=list(BENCHMARKS),
        default=list(BENCHMARKS),
        metavar="NAME",
        help=f"run only these ({', '.join(BENCHMARKS)})",
    )
    args = parser.parse_args(argv)

    info = machine()
    sections = [
        "Machine: {cpu}, {cores} cores, Python {python}, numpy {numpy}, OpenCV {opencv}; "
        "load average {load_avg_1min} at start ({time_utc} UTC){quick}.".format(
            **info, quick=", --quick" if args.quick else ""
        )
    ]
    print(sections[0], flush=True)
    for name in args.only:
        module = BENCHMARKS[name]
        start = time.perf_counter()
        if name == "studio" and (why := bench_studio.available()):
            result = {"skipped": why}
        else:
            result = module.run(quick=args.quick)
        result["machine"] = info
        result["elapsed_s"] = time.perf_counter() - start
        path = write_json(name, result)
        text = module.report(result)
        print("\n" + text, flush=True)
        sections.append(text)
        log(f"{name}: {result['elapsed_s']:.0f} s, wrote {path}")
    end_load = machine()["load_avg_1min"]
    sections.append(f"Load average at the end: {end_load}.")
    print("\n" + sections[-1])
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    (RESULTS_DIR / "summary.md").write_text("\n\n".join(sections) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
