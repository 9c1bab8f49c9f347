"""HLSL's two configuration forms (objects and flat keywords), and the pinned weights of seeded runs."""

from __future__ import annotations

import hashlib
import pathlib
import platform

import numpy as np
import pytest
import torch
from conftest import ONE_ITERATION_SCHEDULE, TINY, assert_same_weights, policy_weights, tiny_model
from stable_baselines3.common.callbacks import BaseCallback

from sb3_hlsl import HLSL, HierarchyConfig, TrainSettings
from sb3_hlsl.hlsl.config import HIERARCHY_FIELDS, SETTINGS_FIELDS
from sb3_hlsl.model import lstm
from sb3_hlsl.training.schedule import QUICK_SETTINGS


def weights_sha256(model: HLSL) -> str:
    """sha256 over the policy's tensors, in key order (names and raw bytes)."""
    digest = hashlib.sha256()
    state = model.policy.state_dict()
    for key in sorted(state):
        digest.update(key.encode())
        digest.update(state[key].detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


#: a schedule that reaches every code path of the engine in seconds: annealed iterations with
#: repulsion sets and the ratio rule, bootstrapped levels, warm-up start variants, cycles with the
#: cycle-start old model, and consolidation phases
RICH_SCHEDULE = [
    {"level": 1, "iterations": 3, "annealed_iterations": 2, "initial_epochs": 1, "const_epochs": 1},
    {"level": 2, "iterations": 3, "annealed_iterations": 2, "initial_epochs": 1, "const_epochs": 1},
    {"level": 1, "iterations": 2, "annealed_iterations": 1, "bootstrap": 2, "initial_epochs": 1, "const_epochs": 1,
     "cycle": 0},
    {"level": 2, "iterations": 2, "annealed_iterations": 1, "initial_epochs": 1, "const_epochs": 1, "cycle": 0},
    {"level": 3, "iterations": 3, "annealed_iterations": 2, "initial_epochs": 1, "const_epochs": 1},
    {"level": 1, "iterations": 2, "annealed_iterations": 1, "bootstrap": 3, "initial_epochs": 1, "const_epochs": 1,
     "cycle": 2},
    {"level": 2, "iterations": 2, "annealed_iterations": 1, "bootstrap": 3, "old_model": "cycle_start",
     "consolidate": True, "initial_epochs": 1, "const_epochs": 1, "cycle": 2},
    {"level": 3, "iterations": 2, "annealed_iterations": 1, "consolidate": True, "initial_epochs": 1,
     "const_epochs": 1, "cycle": 2},
]
_RICH = {"schedule": RICH_SCHEDULE, "grid_points_per_dim": 4, "primitive_random_sequences": 16, "bootstrap_buffer": 60,
         "seed": 0}
_REFERENCE_BUGS = {"fix_mask_padding": False, "fix_cap_edge_flips": False, "fix_full_grid_draws": False,
                   "fix_random_bootstrap_split": False, "skip_discarded_sampling": False}

# Weights of seeded runs, pinned so that a refactor cannot change what a seed trains. History:
# - the code-health refactor (issue 10) kept every one of these bit-exact against main at 26cfca9;
# - the training-speed work (issue 11: the fused C++ LSTM recurrence, fused Adam) changed float
#   rounding, so the values were re-recorded then (same env and gradient step counts).
# A deliberate change of the algorithm or of float rounding updates them, with the reason in the commit.
#
# The values depend on the CPU as well: torch picks its float kernels by instruction set and the
# C++ recurrence is compiled for the machine, so the same code trains other bits on another CPU.
# They are kept per CPU (vendor, torch's CPU capability). The Intel Xeon values are the original
# recording (its capability was not recorded, so they stand for any Intel CPU); the AMD EPYC AVX2
# values were recorded at main 7d08666 and again with the planner work, identical both times.
_INTEL = "GenuineIntel"
_AMD_AVX2 = "AuthenticAMD-AVX2"
PINNED_RUNS = {
    "tiny": (dict(TINY), {
        _INTEL: ("f10b9b6bfa073cde44f4e53d0ac3db78ef04983d2d7f1c87b37b96d3a7f361ce", 2693, 25),
        _AMD_AVX2: ("818a3facf4375f2f24e8ed1776f6e846bb9b81879eb1ce99f88ee91e41557129", 2693, 25),
    }),
    "quick": ({"schedule": "quick", "seed": 0}, {
        _INTEL: ("daa7f8868636029291217c1587f6387fefa557bb8ab39bc3712cb1948b171550", 13179, 51),
        _AMD_AVX2: ("072ecafcbe8669f9694be6548a99b7b1c4de1a3c4f8407b2b2c31f6a409d4eb0", 13179, 51),
    }),
    "quick-reference-bugs": ({"schedule": "quick", "seed": 1, **_REFERENCE_BUGS}, {
        _INTEL: ("48cb3734b1a9c65077cdcb9feb2fd9b76e7753e02c0591f238436bf27f1077e2", 88645, 50),
        _AMD_AVX2: ("6dd1c9d1693a4b866412cc5e32af97ac74ca393ac2d97225ce4e7e5a95bc421b", 88645, 50),
    }),
    "rich": (_RICH, {
        _INTEL: ("ee9e13c0fef991b05af7124d9018533c6b20262bc906977b4f406eb7db96d7b2", 69022, 253),
        _AMD_AVX2: ("0e90c5e6187ae4143002f3077ca12545c010d184203916569fce64a4f96aa30a", 75372, 268),
    }),
    "rich-reference-bugs": ({**_RICH, **_REFERENCE_BUGS}, {
        _INTEL: ("1efcf365dbfedd6340173470aad56264d121475f87e47076e929aea8909e815b", 185767, 278),
        _AMD_AVX2: ("770668fd2b6e0799e8ef93984fdbc666d68f974a04d61fc0e92229b866178ee7", 181505, 270),
    }),
}


def _cpu_key() -> str:
    """``vendor-capability`` of this CPU, e.g. ``AuthenticAMD-AVX2`` (vendor from /proc/cpuinfo on Linux)."""
    vendor = platform.processor() or platform.machine()
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("vendor_id"):
                vendor = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{vendor}-{torch.backends.cpu.get_cpu_capability()}"


def _pinned_for_this_cpu(name: str) -> tuple[str, int, int] | None:
    recorded = PINNED_RUNS[name][1]
    key = _cpu_key()
    return recorded.get(key, recorded.get(key.split("-")[0]))


@pytest.mark.skipif(
    not torch.__version__.startswith("2.13.0") or lstm.lstm_backend() != "cpp" or lstm.cpp_extension() is None,
    reason="the pinned checksums were recorded with torch 2.13.0 (CPU) and the C++ LSTM backend",
)
@pytest.mark.parametrize("name", sorted(PINNED_RUNS))
@pytest.mark.slow
def test_seeded_quick_runs_train_the_pinned_weights(name: str) -> None:
    pinned = _pinned_for_this_cpu(name)
    if pinned is None:
        pytest.skip(f"no checksums recorded for this CPU ({_cpu_key()}): record them from a run of the code they "
                    "must match, and add them to PINNED_RUNS")
    kwargs = PINNED_RUNS[name][0]
    sha, env_steps, gradient_steps = pinned
    model = HLSL("CartPole-mod", **kwargs).learn()
    assert (model.num_timesteps, model.trainer.gradient_steps) == (env_steps, gradient_steps)
    assert weights_sha256(model) == sha


def test_object_form_and_flat_form_build_the_same_model() -> None:
    flat = tiny_model(schedule=ONE_ITERATION_SCHEDULE, n_levels=2, encoder_hidden=8, batch_size=4)
    settings = TrainSettings(grid_points_per_dim=3, primitive_random_sequences=16, bootstrap_buffer=60, batch_size=4)
    objects = HLSL(
        "CartPole-mod", schedule=ONE_ITERATION_SCHEDULE, seed=0,
        hierarchy=HierarchyConfig(n_levels=2, encoder_hidden=8), settings=settings,
    )
    assert objects.hierarchy_config == flat.hierarchy_config == HierarchyConfig(n_levels=2, encoder_hidden=8)
    assert objects.train_settings == flat.train_settings == settings
    assert objects.settings_kwargs == flat.settings_kwargs and objects.hierarchy_kwargs == flat.hierarchy_kwargs
    assert_same_weights(policy_weights(objects.learn()), policy_weights(flat.learn()))


#: the spec's numbers (../shared/spec/hlsl-algorithm.md): what every default must stay
PAPER_HIERARCHY = {"n_levels": 3, "latent_dim": 2, "encoder_hidden": 12, "decoder_hidden": 50, "decoder_layers": 3,
                   "primitive_pairs": 20, "chunk_length": 7, "n_chunks": 10, "code_scale": 2.5}
PAPER_SETTINGS = {
    "grid_points_per_dim": 20, "n_selected": None, "learning_rate": 5e-3, "batch_size": 8, "grad_clip_value": 100.0,
    "grad_clip_norm": 500.0, "primitive_random_sequences": 240, "random_actions": None, "primitive_rounds": 20,
    "primitive_block": 5,
    "bootstrap_buffer": 600, "bootstrap_level2_share": 0.4, "repulsion_prob": 0.5, "logistic_epochs_primitive": 5,
    "bootstrap_initial_epochs": 5, "logistic_epochs_level": 8, "argmax_percentile": 50.0, "warm_percentile": 80.0,
    "length_ties": None, "length_floor_ratio": 5 / 7, "selection_warmup_top_steps": 3, "warmup_top_steps": (4, 7),
    "fix_mask_padding": True, "fix_cap_edge_flips": True, "fix_full_grid_draws": True,
    "fix_random_bootstrap_split": True, "skip_discarded_sampling": True,
}


def _other_value(value: object) -> object:
    """A valid value different from a default (the fields' ranges allow these)."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value / 2
    if isinstance(value, tuple):
        return tuple(v + 1 for v in value)
    return 5  # n_selected: None -> a list of 5


def test_defaults_are_the_papers_values_and_every_flat_keyword_reaches_its_field() -> None:
    assert HierarchyConfig().to_dict() == PAPER_HIERARCHY
    assert TrainSettings().to_dict() == PAPER_SETTINGS
    assert set(HIERARCHY_FIELDS) == set(PAPER_HIERARCHY) and set(SETTINGS_FIELDS) == set(PAPER_SETTINGS)
    for defaults in (PAPER_HIERARCHY, PAPER_SETTINGS):
        for name, default in defaults.items():
            value = _other_value(default)
            if name == "n_levels":
                value = 2
            if name == "length_ties":
                value = "split"
            if name == "random_actions":
                value = "held"
            model = HLSL("CartPole-mod", _init_setup_model=False, **{name: value})
            expected = {**PAPER_HIERARCHY, **PAPER_SETTINGS, name: value}
            got = {**model.hierarchy_kwargs, **model.settings_kwargs}
            assert got == expected, f"the flat keyword {name}={value!r} did not reach (only) its field"
    doc = HLSL.__doc__ or ""
    missing = [name for name in HIERARCHY_FIELDS + SETTINGS_FIELDS if f":param {name}:" not in doc]
    assert not missing, f"HLSL's docstring does not document {missing}"
    assert TrainSettings.with_reference_bugs().to_dict() == {
        **PAPER_SETTINGS, **{k: False for k in PAPER_SETTINGS if k.startswith(("fix_", "skip_"))}}


def test_the_quick_preset_applies_under_flat_keywords_and_not_under_an_object() -> None:
    quick = HLSL("CartPole-mod", schedule="quick", _init_setup_model=False)
    assert quick.settings_kwargs == {**PAPER_SETTINGS, **QUICK_SETTINGS} != PAPER_SETTINGS
    assert HLSL("CartPole-mod", schedule="quick", grid_points_per_dim=3, _init_setup_model=False
                ).settings_kwargs == {**PAPER_SETTINGS, **QUICK_SETTINGS, "grid_points_per_dim": 3}
    given = TrainSettings(batch_size=2)
    assert HLSL("CartPole-mod", schedule="quick", settings=given, _init_setup_model=False
                ).settings_kwargs == {**PAPER_SETTINGS, "batch_size": 2}


def test_configuration_mistakes_are_clear_errors() -> None:
    with pytest.raises(TypeError, match=r"unknown keyword argument\(s\) 'bach_size' \(did you mean 'batch_size'\?\)"):
        HLSL("CartPole-mod", bach_size=4)
    with pytest.raises(TypeError, match=r"TrainSettings given twice.*\['batch_size'\]"):
        HLSL("CartPole-mod", settings=TrainSettings(), batch_size=4)
    with pytest.raises(TypeError, match=r"HierarchyConfig given twice"):
        HLSL("CartPole-mod", hierarchy=HierarchyConfig(), n_levels=2)
    with pytest.raises(TypeError, match="expected a TrainSettings object, got dict"):
        HLSL("CartPole-mod", settings={"batch_size": 4})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="batch_size must be a positive integer"):
        HLSL("CartPole-mod", batch_size=0)
    with pytest.raises(ValueError, match=r"HierarchyConfig\.n_levels must be a positive integer"):
        HLSL("CartPole-mod", n_levels=0)


def test_num_timesteps_is_the_trainers_count() -> None:
    model = tiny_model(schedule=ONE_ITERATION_SCHEDULE)
    assert model.num_timesteps == 0
    model.learn()
    assert model.num_timesteps == model.trainer.env_steps > 0
    model.learn()  # a restart zeroes both (reset_num_timesteps=True)
    assert model.num_timesteps == model.trainer.env_steps


def test_predict_prior_draws_come_from_the_models_seed() -> None:
    obs = np.zeros((3, 4), dtype=np.float32)

    def prior_codes(seed: int) -> np.ndarray:
        model = tiny_model(schedule=ONE_ITERATION_SCHEDULE, seed=seed)
        np.random.seed(123)  # the global generator must not matter
        _, (codes, _) = model.predict(obs)
        return codes[:, -1]

    first, again, other = prior_codes(5), prior_codes(5), prior_codes(6)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    assert len({tuple(row) for row in first}) == 3  # one fresh draw per env


class ThreadProbe(BaseCallback):
    """Records torch's thread count inside training; optionally raises to test the restore on error."""

    def __init__(self, fail: bool = False) -> None:
        super().__init__()
        self.fail = fail
        self.seen: list[int] = []

    def _on_step(self) -> bool:
        self.seen.append(torch.get_num_threads())
        if self.fail:
            raise RuntimeError("probe failure")
        return True


def test_learn_owns_the_thread_count_and_restores_the_callers() -> None:
    caller = torch.get_num_threads()
    other = 2 if caller != 2 else 3
    try:
        torch.set_num_threads(other)
        probe = ThreadProbe()
        tiny_model(schedule=ONE_ITERATION_SCHEDULE).learn(callback=probe)  # n_threads=1 by default
        assert probe.seen == [1] and torch.get_num_threads() == other
        failing = ThreadProbe(fail=True)
        with pytest.raises(RuntimeError, match="probe failure"):
            tiny_model(schedule=ONE_ITERATION_SCHEDULE, n_threads=2).learn(callback=failing)
        assert failing.seen == [2] and torch.get_num_threads() == other
        untouched = ThreadProbe()
        tiny_model(schedule=ONE_ITERATION_SCHEDULE, n_threads=None).learn(callback=untouched)
        assert untouched.seen == [other]
    finally:
        torch.set_num_threads(caller)
    with pytest.raises(ValueError, match="n_threads must be a positive integer or None"):
        HLSL("CartPole-mod", n_threads=0)


def test_the_optimiser_is_fused_adam() -> None:
    from sb3_hlsl.training.vae import make_optimizer

    model = tiny_model(schedule=ONE_ITERATION_SCHEDULE)
    optimizer = make_optimizer(model.hierarchy, 2, 5e-3)
    assert isinstance(optimizer, torch.optim.Adam) and optimizer.defaults["fused"] is True
