"""sha256 of the rich test schedule trained with each option, for comparing two checkouts.

    python benchmarks/results/extensions_timing/option_checksums.py ../old       # 068b2ac: options as flags
    python benchmarks/results/extensions_timing/option_checksums.py . new        # today: options as extensions

The first argument is the checkout to import (its ``sb3_hlsl`` and ``tests/``); "new" passes the
options as extensions (``split_legacy_settings`` turns the old flags into their extensions).
Prints JSON: option -> [sha256 of the policy weights, env steps, gradient steps].
"""

from __future__ import annotations

import hashlib
import json
import sys
from typing import Any

OPTIONS = {
    "free_bits": {"free_bits": 1.0},
    "free_bits_top2": {"free_bits": 1.0, "free_bits_top_level": 2},
    "beta_target": {"beta_target": 0.6},
    "warm_start": {"warm_start_share": 0.5},
    "guard": {"composition_guard": 0.9},
    "combo": {"free_bits": 0.5, "beta_target": 0.8, "warm_start_share": 0.3, "composition_guard": 0.9},
}


def sha(model: Any) -> str:
    digest, state = hashlib.sha256(), model.policy.state_dict()
    for key in sorted(state):
        digest.update(key.encode())
        digest.update(state[key].detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def main() -> None:
    sys.path[:0] = [sys.argv[1], sys.argv[1] + "/tests"]  # the checkout to measure, before the installed one
    from test_config_api import _RICH

    from sb3_hlsl import HLSL

    new = len(sys.argv) > 2 and sys.argv[2] == "new"
    out = {}
    for name, options in OPTIONS.items():
        if new:
            from sb3_hlsl.extensions import split_legacy_settings

            model = HLSL("CartPole-mod", **_RICH, extensions=split_legacy_settings(options)[1]).learn()
        else:
            model = HLSL("CartPole-mod", **_RICH, **options).learn()
        out[name] = (sha(model), model.num_timesteps, model.trainer.gradient_steps)
        print(name, out[name], file=sys.stderr)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
