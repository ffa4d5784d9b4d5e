description: >
  The default recipe (what `python -m apaa_jax.train env=X` runs): Brax SAC's loop shape (many
  envs per seed, several updates of a larger batch per vectorised step), the tanh-squashed
  policy head, observation normalisation, lr 6e-4 and no added exploration noise, plus a few
  per-task choices below. Every algorithm gets the same keys, so `algo=sac` beside `algo=apaa`
  is a fair comparison. Each choice and its evidence: docs/presets.md.
defaults:
  num_seeds: 1
  num_envs: 128
  total_steps: 1048576
  warmup_steps: 8192
  updates_per_step: 32
  batch_size: 512
  buffer_size: 1000000
  eval_every: 131072
  eval_episodes: 10
  agent:
    normalize_observations: true
    squash: true
    actor_lr: 6.0e-4
    critic_lr: 6.0e-4
    exploration_noise_std: 0.0
    target_entropy: auto  # SAC-t's H̄ = −|A|/2 of the task's registered action size (Brax SAC's)
algos:
  sac_t:
    agent:
      alpha: 1.0
  ddpg:  # a deterministic actor explores only by its noise
    agent:
      exploration_noise_std: 0.2
  td3:
    agent:
      exploration_noise_std: 0.2
envs:
  ant:
    total_steps: 3145728
    agent:
      critic_layer_norm: true
  halfcheetah:
    total_steps: 2097152
    ls_iterations: 4
    n_step: 3
    agent:
      critic_layer_norm: true
  hopper:
    total_steps: 1048576
    ls_iterations: 4
    n_step: 3
  walker2d:
    total_steps: 2097152
    ls_iterations: 4
    n_step: 3
    agent:
      critic_layer_norm: true
  humanoid:
    total_steps: 3145728
    n_step: 3
    start_pool: 8
  pendulum:  # the no-argument demo: sized for a 2-core CPU
    total_steps: 20480
    num_envs: 16
    updates_per_step: 8
    batch_size: 256
    buffer_size: 100000
    warmup_steps: 2048
    eval_every: 2048
