description: >
  Massively parallel first cut: many envs per seed, a larger batch and several gradient
  iterations per vectorised step (UTD = updates_per_step / num_envs). The learner's math is
  the paper's; only the loop's shape differs. Not yet tuned per task.
defaults:
  num_seeds: 1
  num_envs: 128
  total_steps: 1000000
  warmup_steps: 8192
  updates_per_step: 32
  batch_size: 512
  buffer_size: 1000000
  eval_every: 16384
  eval_episodes: 10
