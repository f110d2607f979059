# The demo job (`mpigen generate` with no arguments runs exactly this; see datagen.config.demo_config).
# 8 scenes, one per (scene type, problem type) entry of the paper's mix, one start/target pair
# each, both experts, both directions: 32 problems.
num_scenes: 8
num_problems: null
experts: both
seed: 0
output: data/demo
scenes_per_shard: 4
problem_timeout_s: 60.0
scenes:
  order: round_robin        # scene i takes mix entry i mod 8 (every scene type appears)
  candidates_per_set: 1
  max_pairs: 1
split: {train: 0.5, val: 0.25, test: 0.25}
# Ray's dashboard: `mpigen generate --dashboard` (or ray: {include_dashboard: true}), bound to
# 127.0.0.1; without it the demo runs on a lean local cluster (ray.lean_local)
