description: >
  The throughput regime, the GPU's recipe: 1,024 envs per seed, 8 updates of batch 8,192 per vectorised
  step (64 sampled transitions per env step), critic LayerNorm, observation normalisation, 3-step
  returns, the tanh-squashed head, lr 3e-4, a budget per task; DDPG and TD3 explore with noise 0.2.
  Each choice and its evidence: docs/presets.md.
defaults:
  num_seeds: 1
  num_envs: 1024
  total_steps: 33554432
  warmup_steps: 32768
  updates_per_step: 8
  batch_size: 8192
  buffer_size: 2097152
  n_step: 3
  eval_every: 1048576
  eval_episodes: 10
  checkpoint_every: 8388608
  agent:
    normalize_observations: true
    critic_layer_norm: true
    squash: true
    actor_lr: 3.0e-4
    critic_lr: 3.0e-4
    exploration_noise_std: 0.0
    target_entropy: auto  # SAC-t's H̄ = −|A|/2 of the task's registered action size
algos:
  ddpg:
    agent:
      exploration_noise_std: 0.2
  td3:
    agent:
      exploration_noise_std: 0.2
envs:
  halfcheetah:
    ls_iterations: 4
  hopper:
    total_steps: 16777216
    ls_iterations: 4
  walker2d:
    ls_iterations: 4
  humanoid:
    start_pool: 8
  pendulum:  # sized for a 2-core CPU, as the fast preset's demo
    total_steps: 20480
    num_envs: 16
    updates_per_step: 8
    batch_size: 256
    buffer_size: 100000
    warmup_steps: 2048
    eval_every: 2048
    n_step: 1
    checkpoint_every: 100000
