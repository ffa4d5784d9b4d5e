"""Command line: ``python -m apaa_jax.train env=humanoid algo=apaa num_seeds=10 ...``.

Every key of ``apaa_jax.config.TrainConfig`` can be set as ``key=value`` (nested keys as
``agent.alpha=0.2``) over a preset: ``fast``, the default recipe, unless ``preset=paper`` (the
paper protocol) or ``preset=none`` names another.
``resume=RUN_DIR`` continues a run from its newest checkpoint: its config.yaml is the base
and the other keys given override it (only ``total_steps`` and output keys may change).
Under ``JAX_COORDINATOR_ADDRESS``/``JAX_NUM_PROCESSES``/``JAX_PROCESS_ID`` (one process per
host) it joins ``jax.distributed`` first and spreads the seeds over all hosts' devices.
Compiled programs are cached on disk (``apaa_jax.runs.compile_cache``), so a relaunch skips them.
Exit codes: 0 done, 2 bad configuration (nothing written), 3 a non-finite loss or parameter,
74 a save failed (disk full or read-only; resume once it is fixed), 75 stopped by SIGTERM/SIGINT
after a checkpoint, or at once by a later signal (resume to go on; ``apaa_jax.runs.signals``). A key given
twice is refused (exit 2). See docs/reliability.md.
"""

from __future__ import annotations

import sys
from typing import Sequence

from apaa_jax import agents, envs
from apaa_jax.config.cli import HELP_WORDS, arguments, asks_for_help, fail
from apaa_jax.config import DEFAULT_PRESET, NO_PRESET, available_presets, build_config, describe_fields, parse_overrides
from apaa_jax.config.plugins import import_plugins
from apaa_jax.core.errors import ConfigError, NonFiniteError

USAGE = """usage: python -m apaa_jax.train [key=value ...]

Train an off-policy agent on the device. Steps count per seed.
Examples:
  python -m apaa_jax.train                                   # a pendulum demo, minutes on a CPU
  python -m apaa_jax.train env=humanoid                      # the default recipe, sized for one GPU
  python -m apaa_jax.train env=humanoid preset=paper num_seeds=10
  python -m apaa_jax.train env=ant agent.alpha=0.2 run_dir=runs/ant-alpha02
  python -m apaa_jax.train resume=runs/ant-alpha02            # continue it after a crash

Presets: {presets}
Algorithms: {algorithms}
Tasks (env=NAME):
{tasks}
Keys (type, the bare field value, the preset's, meaning){which}:
{fields}
"""


def usage(overrides: dict[str, str]) -> str:
    """The help text; ``algo=NAME`` (and ``preset=NAME``) among ``overrides`` narrow the key table to
    the keys that algorithm reads, valued as it gets them under that preset."""
    import_plugins(overrides.get("plugins"))  # their algorithms and tasks are listed too
    algo, preset = overrides.get("algo"), overrides.get("preset", DEFAULT_PRESET) or NO_PRESET
    if algo is not None and algo not in agents.ALGORITHMS:
        raise ConfigError(f"algo: unknown algorithm {algo!r}; allowed: {', '.join(agents.ALGORITHMS)}")
    which = (f"; the keys algo={algo} reads, as it gets them" if algo is not None
             else "; algo=NAME --help lists only the keys NAME reads")
    return USAGE.format(presets=", ".join(available_presets()), algorithms=", ".join(agents.ALGORITHMS),
                        tasks=task_list(), which=which, fields=describe_fields(algo, preset))


def task_list() -> str:
    """The registered tasks, one a line: name, action size, time limit and description (``apaa_jax.envs``)."""
    specs = [envs.env_spec(name) for name in envs.ENV_NAMES]
    width = max(len(spec.name) for spec in specs)
    return "\n".join(f"  {spec.name:<{width}}  |A| = {spec.action_size:<3} {spec.episode_length:>5} steps  "
                     f"{spec.description}" for spec in specs)


def main(argv: Sequence[str] | None = None) -> int:
    argv = arguments(argv)
    if asks_for_help(argv):
        try:
            print(usage(parse_overrides([a for a in argv if a not in HELP_WORDS])))
        except ConfigError as err:
            return fail(err, 2)
        return 0
    try:
        overrides = parse_overrides(argv)
        if overrides.get("resume"):
            from apaa_jax.runs.resume import resume_config  # the run's config.yaml under the overrides

            cfg = resume_config(overrides)
        else:
            cfg = build_config(overrides)
    except ConfigError as err:
        return fail(err, 2)

    from apaa_jax.runs.compile_cache import enable_persistent_cache  # imported after validation: jax is slow
    from apaa_jax.runs.distributed import initialize_from_env
    from apaa_jax.runs.logger import run_summary
    from apaa_jax.runs.loop import train
    from apaa_jax.runs.signals import EXIT_INTERRUPTED, graceful_stop, signal_name, stop_requested

    try:
        with graceful_stop():
            initialize_from_env()
            enable_persistent_cache()
            result = train(cfg)
    except ConfigError as err:
        return fail(err, 2)
    except NonFiniteError as err:
        return fail(err, 3)
    except OSError as err:
        from apaa_jax.runs.faults import EXIT_DISK, as_disk_error

        disk = as_disk_error(err, cfg.resume or cfg.run_dir)
        if disk is None:
            raise
        return fail(disk, EXIT_DISK)
    if not result.finished and stop_requested():
        last = result.rows[-1]  # the epoch in progress ran to its end: its row is written, then the checkpoint
        print(f"stopped by {signal_name()} after epoch {last['epoch'] + 1} of {cfg.num_epochs}: its metrics row is "
              f"written and a checkpoint saved at {last['env_steps']:,} env steps per seed; "
              f"continue with: python -m apaa_jax.train resume={result.run_dir}", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
    print(run_summary(result, cfg))
    return 0


if __name__ == "__main__":
    sys.exit(main())
