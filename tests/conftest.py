"""Shared test settings: small networks and budgets on the cheap pendulum env."""

TINY = {
    "env": "pendulum",
    "agent.hidden_sizes": "32,32",
    "batch_size": 64,
    "buffer_size": 5000,
    "eval_episodes": 2,
    "tensorboard": False,
}

# The learning test's settings: APAA reaches about -250 in 8,000 steps (~40 s on 2 CPU cores).
LEARN = {
    "env": "pendulum",
    "total_steps": 8000,
    "warmup_steps": 1000,
    "eval_every": 2000,
    "eval_episodes": 10,
    "batch_size": 128,
    "buffer_size": 20000,
    "tensorboard": False,
    "agent.hidden_sizes": "64,64",
}
# A random policy scores about -1,200 to -1,500 per 200-step pendulum episode (checked in test_trainer).
LEARNED_RETURN = -600.0
