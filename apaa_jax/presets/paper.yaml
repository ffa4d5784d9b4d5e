description: >
  The paper protocol (APAA paper, Table 1; SPEC §5): one env per seed, one gradient
  iteration of batch 256 per env step, 1M-transition replay, 1M env steps, evaluation every
  500 env steps with 10 rollouts, 10 seeds. The network and learner values are the
  AgentConfig defaults, which already are Table 1's. Warm-up is this project's choice (the
  paper names none): 10,000 uniform random steps. Hopper, walker2d and halfcheetah cap MJX's line search
  at 4 steps per solver iteration (ls_iterations; ant's and humanoid's own setting): on a GPU at 1 env
  per seed it cuts their step cost several-fold, and along random rollouts the next
  observation is unchanged (bit-identical on hopper, within 2e-7 relative on walker2d and
  3e-7 on halfcheetah; experiments/bench_env_step.py). Halfcheetah's cap dates from 2026-12-20;
  its results in docs/results.md were run with its own 50 steps, the same physics to that precision.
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
