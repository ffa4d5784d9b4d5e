description: >
  The paper protocol (APAA paper, Table 1; docs/algorithm.md#the-paper-protocol): one env per seed, one
  iteration of batch 256 per env step, 1M replay and env steps, evaluation every 500 env steps (10
  rollouts), 10 seeds, 10,000 uniform warm-up steps (the project's choice), Table 1's τ_a = 1 for DDPG and
  TD3 too, Fig. 5's value bias from 1,000 buffer states. Hopper, walker2d, halfcheetah cap MJX's line
  search at 4 (same physics, cheaper). docs/presets.md.
defaults:
  num_seeds: 10
  num_envs: 1
  total_steps: 1000000
  warmup_steps: 10000
  updates_per_step: 1
  batch_size: 256
  buffer_size: 1000000
  eval_every: 500
  eval_episodes: 10
  buffer_bias: true  # Appendix G's Fig. 5: Q at 1,000 collected (state, action) pairs against rollouts from them
algos:  # Table 1's τ_a = 1 for all algorithms, over DDPG's and TD3's canonical target actor
  ddpg:
    agent:
      tau_actor: 1.0
  td3:
    agent:
      tau_actor: 1.0
envs:
  hopper:
    ls_iterations: 4
  walker2d:
    ls_iterations: 4
  halfcheetah:
    ls_iterations: 4
  pendulum:
    total_steps: 20000
    warmup_steps: 1000
