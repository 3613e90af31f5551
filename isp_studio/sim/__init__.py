"""The parts of the 2-D world that `isp_studio.sim2d.World` assembles, one module each.

- `bodies`: the tick, the sizes, masses and materials of bodies, collision categories, kinds.
- `agents`: agent state and scripts (constant, crossing, head-on, wandering, lead) and polite
  yielding to the ego.
- `camera`: the numpy ray-caster that reproduces Chipmunk's shape tests, and the 2.5-D camera
  rendering built on it.
- `truth`: ground truth for the metrics (time to collision, clearance, τ per visible label).
- `scenarios`: the scenario registry and builders.

`isp_studio.sim2d` re-exports the public names; import them from there.
"""
