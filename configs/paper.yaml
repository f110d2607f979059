# The paper-scale job: ~3.27 M attempted problems over the paper's scene mix, both experts.
# Run on a cluster (docs/cluster.md): mpigen generate --config configs/paper.yaml --address auto \
#   --out s3://BUCKET/mpigen/paper-v1 --resume
num_problems: 3270000
experts: both
seed: 0
output: s3://CHANGE-ME/mpigen/paper-v1
scenes_per_shard: 64            # ~6,000 problems a shard
problem_timeout_s: 60.0         # hard limit per problem (a pair's two directions get 2x)
scene_timeout_s: 300.0
scenes:
  order: mix                    # the paper's mix (scenes.config.ProblemMix default)
  candidates_per_set: 7         # 7 x 7 pairs a scene, forward and backward
expert_configs:
  # Our deterministic defaults (planner budgets counted in AIT* iterations, so a seed gives the same
  # dataset; time_limit_s is only the safety cap, recorded as `timeout`). bench/experts.py measured
  # their paths within ~10 % of a paper-style 20 s budget at a fraction of the time.
  # To mimic the paper's budget instead (not bit-reproducible: it stops on wall time):
  #   global: {termination: time, planner_budget_s: 20.0, min_time_s: 15.0, time_limit_s: 60.0}
  # Counting the paper's 20 s in iterations does not work: the check rate falls as AIT*'s graph
  # grows, so 100,000 checks take ~60 s and most problems would hit the cap.
  global: {time_limit_s: 60.0}
  hybrid: {time_limit_s: 60.0}
split: {train: 0.9, val: 0.05, test: 0.05}
ray:
  scenes_per_task: 1
  max_retries: 3
  # no include_dashboard: with --address the cluster's head has its own dashboard (docs/cluster.md);
  # a local try-out of this config runs lean (ray.lean_local) unless `mpigen generate --dashboard`
