description: >
  Massively parallel first cut: many envs per seed, a larger batch, several gradient
  iterations per vectorised step (UTD = updates_per_step / num_envs) and observation
  normalisation (Brax SAC's settings on humanoid). The learner's math is the paper's; only
  the loop's shape and the inputs' scaling differ. The same keys apply to every algorithm,
  so `algo=sac preset=fast` is the fair comparison. Not yet tuned per task (no per-env
  learning settings until they are measured: experiments/time_to_return.py). Hopper and
  walker2d cap MJX's line search at 4 steps (ls_iterations, as in the paper preset: the same
  physics along random rollouts, a fraction of the step's work); time_to_return.py gives
  Brax's runs the same cap. The policy head is tanh-squashed (agent.squash, SPEC §1's option;
  Brax SAC's head): with the literal unsquashed head σ runs away within ~1,000 updates on
  humanoid and hopper (docs/results.md). Evaluation every 131,072 env steps (1,024 vectorised
  steps at 128 envs): a humanoid evaluation is 1,000 sequential steps (~1.7 s on an H200 at
  10 envs, BENCHMARKS §7), about as long as the 16,384 env steps of training between two
  evaluations at the previous setting (~1.8 s at BENCHMARKS §2's 9,269 env steps/s).
defaults:
  num_seeds: 1
  num_envs: 128
  total_steps: 1000000
  warmup_steps: 8192
  updates_per_step: 32
  batch_size: 512
  buffer_size: 1000000
  eval_every: 131072
  eval_episodes: 10
  agent:
    normalize_observations: true
    squash: true
envs:
  hopper:
    ls_iterations: 4
  walker2d:
    ls_iterations: 4
