description: >
  Massively parallel first cut: many envs per seed, a larger batch, several gradient
  iterations per vectorised step (UTD = updates_per_step / num_envs) and observation
  normalisation (Brax SAC's settings on humanoid). The learner's math is the paper's; only
  the loop's shape and the inputs' scaling differ. The same keys apply to every algorithm,
  so `algo=sac preset=fast` is the fair comparison. Not yet tuned per task (no per-env
  learning settings until they are measured: experiments/time_to_return.py). Hopper,
  walker2d and halfcheetah cap MJX's line search at 4 steps (ls_iterations, as in the paper preset:
  the same physics along random rollouts, a fraction of the step's work; halfcheetah's since
  2026-12-20, when its first 131,072 env steps, compile included, ran at 3,900 env steps/s on an
  H200 against capped hopper's 8,970, BENCHMARKS §12); time_to_return.py gives
  Brax's runs the same cap. The policy head is tanh-squashed (agent.squash, SPEC §1's option;
  Brax SAC's head): with the literal unsquashed head σ runs away within ~1,000 updates on
  humanoid and hopper (docs/results.md). Evaluation every 131,072 env steps (1,024 vectorised
  steps at 128 envs): a humanoid evaluation is 1,000 sequential steps (~1.7 s on an H200 at
  10 envs, BENCHMARKS §7), about as long as the 16,384 env steps of training between two
  evaluations at the previous setting (~1.8 s at BENCHMARKS §2's 9,269 env steps/s).
  Learning rate 6e-4 for every network and no added exploration noise (the stochastic policy
  explores), as Brax SAC's humanoid settings; SAC-t's target entropy −|A|/2 per task and its
  initial α = 1 (the algos section), Brax's (the paper's 0.5 is for its unsquashed head; the
  humanoid runs of BENCHMARKS §9 set α₀ = 1 by hand before 2026-12-17; with it SAC-t reached
  8,000 on humanoid in 423 s, BENCHMARKS §11). Until 2026-12-14 this preset kept the paper's
  lr 3e-4 and N(0, 0.2²) noise added to every collected action; on humanoid (one seed, H100,
  BENCHMARKS §9) APAA without the noise and at 6e-4 averaged 671 over nine evaluations to
  590k env steps against 572 with them. Hopper, walker2d, halfcheetah and humanoid take
  three-step returns (n_step: 3, every algorithm), each where they raised one learner's mean
  evaluation return clearly and lowered neither's (BENCHMARKS §9): on a shrunk version of this
  preset (2-core CPU, 2 seeds, 40,960 env steps) APAA 3.1x and SAC 2.0x on hopper, APAA 1.27x
  and SAC 1.53x on walker2d, APAA 2.1x and SAC 0.98x on halfcheetah; on humanoid (H200, one
  seed, 1M env steps) APAA 1.7x, its over-estimate down from thousands to about +200. Ant keeps
  one-step targets: in the same CPU check neither learner got anywhere, SAC less with n = 3, and
  with ant's entry below (a 64-env version of this preset, 163,840 env steps, 2026-12-20) n = 3
  lowered APAA's mean return to 0.71x (its Λ fell to 0) while it raised SAC's 1.27x.
  Halfcheetah and walker2d also take LayerNorm in the critics (critic_layer_norm, every
  algorithm) and, for APAA (their algos sections), SPEC §2's independent critic loss
  (critic_loss: Q1 and Q2 each regressed on the target; other algorithms have no such loss), by
  the same rule (BENCHMARKS §9, the same shrunk CPU check, 2026-12-15 and 2026-12-17, each comparison inside one session): on
  halfcheetah APAA's mean return 4.1x and SAC's 1.56x, on walker2d APAA's 2.6x and SAC's 2.7x,
  APAA's over-estimate gone on both. Ant takes both too, by the same rule (the 2-core CPU, one seed
  per variant, one cohort, 64 envs and 16 updates per vectorised step, 163,840 env steps,
  2026-12-19): APAA's mean return 3.1x (its Λ no longer falls to 0 and its policy no longer
  collapses) and SAC's 1.55x, though APAA stays far below SAC there. Hopper keeps neither (LayerNorm lowered SAC's mean to
  0.73x there), nor humanoid: on an H100 (one seed, 852k env steps,
  2026-12-17) they lowered APAA's mean return to 0.71x and SAC-t's to 0.79x.
  Humanoid starts its training episodes from a pool of 8 initial states per env (start_pool,
  every algorithm; evaluation resets afresh), which keeps MJX's reset out of the training loop's
  program: on an H200 (2026-12-20, one call, empty compile caches) 39.2 s from launch to the first
  update against 52.8 s; SAC-t with it, one seed, reached 8,000 after 2.23M env steps (272 s)
  where the run without it of 2026-12-17 needed 3.28M (423 s, on a machine that started slower),
  so no sign that fixed starts hurt humanoid (BENCHMARKS §2 and §11). The other tasks keep a fresh
  reset per episode: on hopper and walker2d (the shrunk CPU check) the pool moved APAA's and SAC's
  mean returns 0.84-1.13x, three of four below 1, no effect two seeds tell from noise.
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
algos:
  sac_t:
    agent:
      alpha: 1.0
envs:
  ant:
    total_steps: 3145728
    agent:
      target_entropy: -4.0
      critic_layer_norm: true
    algos:
      apaa:
        agent:
          critic_loss: independent
  halfcheetah:
    total_steps: 2097152
    ls_iterations: 4
    n_step: 3
    agent:
      target_entropy: -3.0
      critic_layer_norm: true
    algos:
      apaa:
        agent:
          critic_loss: independent
  hopper:
    total_steps: 1048576
    ls_iterations: 4
    n_step: 3
    agent:
      target_entropy: -1.5
  walker2d:
    total_steps: 2097152
    ls_iterations: 4
    n_step: 3
    agent:
      target_entropy: -3.0
      critic_layer_norm: true
    algos:
      apaa:
        agent:
          critic_loss: independent
  humanoid:
    total_steps: 3145728
    n_step: 3
    start_pool: 8
    agent:
      target_entropy: -8.5
  pendulum:  # the no-argument demo: sized for a 2-core CPU
    total_steps: 20480
    num_envs: 16
    updates_per_step: 8
    batch_size: 256
    buffer_size: 100000
    warmup_steps: 2048
    eval_every: 2048
    agent:
      target_entropy: -0.5
