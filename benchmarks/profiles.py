"""Where the time goes: pyinstrument profiles of the pipeline and the headless tick.

`python -m benchmarks.profiles [--quick]` writes one text tree per case to
`benchmarks/results/profile_<case>.txt` and prints each tree's heaviest frames. The cases:

- `pipeline_full_640`, `pipeline_band_640`: `run_pipeline` on crowd frames at 640×480;
- `pipeline_band_crowd1`, `pipeline_band_crowd1000`: the band-only pipeline on crowd frames
  with 1 and with 1000 agents (what grows with the number of entities);
- `tick_320`: `Session.tick` (render + pipeline + step + metrics) of crowd at 320×240.

Sampling (pyinstrument, 0.1 ms interval) rather than cProfile, whose per-call overhead would
inflate exactly the small numpy calls that dominate here.
"""

from __future__ import annotations

import argparse
import sys

from pyinstrument import Profiler

from isp_studio.isp.pipeline import initial_state, run_pipeline
from isp_studio.runtime import Session

from .bench_pipeline import collect_frames, params_for
from .common import RESULTS_DIR, log


def _profile_pipeline(frames, params, *, full: bool, reps: int) -> Profiler:
    state = initial_state(params.perception.window_frames)
    for frame in frames[:10]:  # warm-up: caches, state growth
        state = run_pipeline(frame, params, state, full=full).state
    profiler = Profiler(interval=1e-4)
    profiler.start()
    for i in range(reps):
        state = run_pipeline(frames[i % len(frames)], params, state, full=full).state
    profiler.stop()
    return profiler


def _profile_tick(params, *, reps: int, agents: int | None = None) -> Profiler:
    session = Session(params, "crowd", 0, agents=agents)
    for _ in range(10):
        session.tick()
    profiler = Profiler(interval=1e-4)
    profiler.start()
    for _ in range(reps):
        if session.done:
            break
        session.tick()
    profiler.stop()
    return profiler


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.profiles", description=__doc__)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    reps = 300 if args.quick else 1500
    p640, p320 = params_for(640, 480), params_for(320, 240)
    frames = collect_frames(p640, 60)
    crowd1 = collect_frames(p640, 60, agents=1)
    crowd1000 = collect_frames(p640, 60, agents=1000)
    cases = {
        "pipeline_full_640": lambda: _profile_pipeline(frames, p640, full=True, reps=reps),
        "pipeline_band_640": lambda: _profile_pipeline(frames, p640, full=False, reps=reps),
        "pipeline_band_crowd1": lambda: _profile_pipeline(crowd1, p640, full=False, reps=reps),
        "pipeline_band_crowd1000": lambda: _profile_pipeline(
            crowd1000, p640, full=False, reps=reps
        ),
        "tick_320": lambda: _profile_tick(p320, reps=reps // 3),
    }
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    for name, run in cases.items():
        log(f"profile: {name}")
        text = run().output_text(unicode=True, color=False, show_all=False)
        path = RESULTS_DIR / f"profile_{name}.txt"
        path.write_text(text)
        print(f"\n== {name} ({path.name})\n" + "\n".join(text.splitlines()[:45]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
