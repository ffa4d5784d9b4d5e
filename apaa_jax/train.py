"""Command line: ``python -m apaa_jax.train env=humanoid algo=apaa num_seeds=10 ...``.

Every key of ``apaa_jax.config.TrainConfig`` can be set as ``key=value`` (nested keys as
``agent.alpha=0.2``); ``preset=paper`` or ``preset=fast`` applies a preset underneath.
Exit codes: 0 done, 2 bad configuration (nothing written), 3 a non-finite loss or parameter.
"""

from __future__ import annotations

import sys
from typing import Sequence

from apaa_jax.config import ConfigError, available_presets, build_config, describe_fields

USAGE = """usage: python -m apaa_jax.train [key=value ...]

Train an off-policy agent on the device. Steps count per seed.
Examples:
  python -m apaa_jax.train                                   # hopper, small CPU budget
  python -m apaa_jax.train env=humanoid preset=paper num_seeds=10
  python -m apaa_jax.train env=ant agent.alpha=0.2 run_dir=runs/ant-alpha02

Presets: {presets}
Keys (type, default, meaning):
{fields}
"""


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(USAGE.format(presets=", ".join(available_presets()), fields=describe_fields()))
        return 0
    try:
        cfg = build_config(argv)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2

    from apaa_jax.loop import NonFiniteError, train  # imported after validation: jax start-up is slow

    try:
        result = train(cfg)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except NonFiniteError as err:
        print(f"error: {err}", file=sys.stderr)
        return 3
    last = result.rows[-1] if result.rows else {}
    print(f"done: {last.get('env_steps', 0):,} env steps per seed, final eval return "
          f"{last.get('eval_return_mean', float('nan')):.1f}; run directory {result.run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
