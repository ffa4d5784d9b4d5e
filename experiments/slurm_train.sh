#!/bin/bash
# Train under Slurm and stop cleanly before the job's time limit (docs/reliability.md#under-slurm):
#
#     sbatch experiments/slurm_train.sh env=humanoid run_dir=runs/humanoid-1
#     sbatch experiments/slurm_train.sh resume=runs/humanoid-1      # after it exits 75, to go on
#
# --signal=B:TERM@N sends SIGTERM to this batch shell N seconds before the time limit; the shell
# passes it on to the run, which saves a checkpoint at its next epoch boundary and exits 75. N must
# exceed one epoch, one evaluation and one save of the run (twice that if the signal can land in a
# periodic save); the table in docs/reliability.md gives them for the presets. At the limit itself
# Slurm signals every process of the job: a run still stopping then counts that as a later signal
# and stops at once, keeping its newest complete checkpoint.
#SBATCH --job-name=apaa_jax
#SBATCH --time=04:00:00
#SBATCH --signal=B:TERM@180
#SBATCH --gpus=1

trap 'kill -TERM "$child" 2>/dev/null' TERM  # bash runs the trap once the wait below returns early
"${PYTHON:-python3}" -m apaa_jax.train "$@" &
child=$!
wait "$child"  # returns at once when the trap has run ...
wait "$child"  # ... so wait again: the run's own exit code (0 done, 75 stopped with a checkpoint)
