"""BestPhase: the run ends with the weights of the phase the planner scores best, measured apart from training."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch
from conftest import assert_same_weights, policy_weights, tiny_model

from sb3_hlsl import HLSL
from sb3_hlsl.extensions import BestPhase, ExtensionError


def hierarchy_weights(model) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.hierarchy.state_dict().items()}


def test_measuring_every_phase_changes_no_training_and_ties_keep_the_last_phase():
    plain = tiny_model().learn()
    scored = tiny_model(extensions=[BestPhase()])
    records = []
    while not scored.trainer.done:
        records.append(scored.trainer.run_iteration())
    assert_same_weights(policy_weights(plain), policy_weights(scored))
    # the quick schedule: L1, L2, L1 on L2, L3, L1 on L3; candidates from the first level-3 phase (index 3)
    logged = [r.phase_index for r in records if "best_phase/score" in r.extension_scalars]
    assert logged == [3, 4]
    ends = [r.extension_scalars for r in records[3:]]
    assert 0.0 <= ends[0]["best_phase/score"] == ends[1]["best_phase/score"] <= 1.0  # a tie (tiny skills fall)
    assert ends[1]["best_phase/best_phase"] == 4.0


def test_the_run_ends_with_the_best_scoring_phase(monkeypatch):
    scores = iter([0.9, 0.2])  # phase 3 scores better than the last phase
    model = tiny_model(extensions=[BestPhase()])
    monkeypatch.setattr(BestPhase, "score", lambda self, trainer: next(scores))
    at_phase_end = {}
    while not model.trainer.done:
        record = model.trainer.run_iteration()
        at_phase_end[record.phase_index] = hierarchy_weights(model)
        if record.phase_index == 4:
            assert record.extension_scalars["best_phase/best_phase"] == 3.0
            assert record.extension_scalars["best_phase/best_score"] == 0.9
    assert_same_weights(at_phase_end[3], hierarchy_weights(model))
    plain = tiny_model().learn()
    assert not all(torch.equal(a, b) for a, b in zip(hierarchy_weights(plain).values(),
                                                     hierarchy_weights(model).values(), strict=True))


def test_the_best_phase_survives_a_save_and_resume(tmp_path, monkeypatch):
    monkeypatch.setattr(BestPhase, "score", lambda self, trainer: 1.0 if trainer.phase_index == 3 else 0.0)
    model = tiny_model(extensions=[BestPhase()])
    while model.trainer.phase_index < 4:
        model.trainer.run_iteration()
    phase3 = hierarchy_weights(model)
    model.save(tmp_path / "mid.zip")
    resumed = HLSL.load(tmp_path / "mid.zip", env=gym.make("CartPole-mod"))
    resumed.learn(reset_num_timesteps=False)
    assert_same_weights(phase3, hierarchy_weights(resumed))


def test_best_phase_rejects_bad_fields_and_envs_without_planner_tasks():
    with pytest.raises(ExtensionError, match="episodes must be an integer >= 1"):
        BestPhase(episodes=0)
    with pytest.raises(ExtensionError, match="tasks must be a list of"):
        BestPhase(tasks=["fly"])
    with pytest.raises(ExtensionError, match=r"tasks=\[\] has nothing to score: .* or survival=true"):
        BestPhase(tasks=[])
    with pytest.raises(ExtensionError, match="from_phase must be None or a phase index >= 0"):
        BestPhase(from_phase=-1)
    with pytest.raises(ExtensionError, match="survival must be true or false"):
        BestPhase(survival="yes")
    with pytest.raises(ExtensionError, match="survival_starts must be an integer >= 1"):
        BestPhase(survival=True, survival_starts=0)
    with pytest.raises(ExtensionError, match=r"from_phase=9 is past the schedule's last phase \(4\)"):
        tiny_model(extensions=[BestPhase(from_phase=9)])
    planner_only = r"BestPhase measures with the skill planner, whose tasks are CartPole-mod's; the env batches as"
    with pytest.raises(ExtensionError, match=planner_only + " BatchPendulum"):
        tiny_model("Pendulum-v1", extensions=[BestPhase()])


def test_the_selection_score_caps_shares_and_pays_for_falling_skills():
    from sb3_hlsl.extensions.best_phase import selection_score

    shares = {"1": {"hold": 0.1}, "2": {"hold": 1.4, "goto+10": 0.5}, "3": {"hold": None, "goto+10": 0.7}}
    assert selection_score(shares) == pytest.approx((1.0 + 0.5 + 0.0 + 0.7) / 4)  # levels >= 2, capped, None = 0
    assert selection_score(shares, survival=0.5) == pytest.approx(0.5 * selection_score(shares))
    assert selection_score({"1": {"hold": 1.0}}) == 0.0


def test_with_survival_the_score_is_the_planners_times_the_top_levels_survival():
    from sb3_hlsl.sampling.selection import latent_grid

    model = tiny_model(extensions=[BestPhase(survival=True, survival_starts=3)])
    while model.trainer.phase_index < 3:
        model.trainer.run_iteration()
    best = model.trainer.extensions[0]
    assert isinstance(best, BestPhase)
    rng_state, gen_state = model.trainer.rng.bit_generator.state, model.trainer.generator.get_state()
    steps = model.trainer.env_steps
    alive = best.top_survival(model.trainer, 3)
    assert best.top_survival(model.trainer, 3) == alive  # the same starts every time
    assert model.trainer.env_steps > steps  # its rollouts count as env steps, and draw from no training stream
    assert model.trainer.rng.bit_generator.state == rng_state
    assert torch.equal(model.trainer.generator.get_state(), gen_state)
    # by hand: the probe grid, 3 reset starts each from the extension's seed, argmax, the level's horizon
    from sb3_hlsl.envs import make_batch_env
    from sb3_hlsl.sampling.rollout import rollout

    codes = torch.from_numpy(latent_grid(4, 2)).repeat_interleave(3, dim=0)
    env = make_batch_env("CartPole-mod", len(codes), best.seed, time_limit=False)
    batch, _ = rollout(model.hierarchy, 3, codes, env)
    env.close()
    assert alive == pytest.approx(1.0 - batch.terminated.float().mean().item())
    records = []
    while not model.trainer.done:
        records.append(model.trainer.run_iteration())
    ends = [r.extension_scalars for r in records if "best_phase/score" in r.extension_scalars]
    assert len(ends) == 2 and all(0.0 <= e["best_phase/survival"] <= 1.0 for e in ends)
    assert all(e["best_phase/score"] <= e["best_phase/survival"] + 1e-12 for e in ends)  # a share <= 1, times it


def test_with_no_tasks_the_score_is_the_upper_levels_mean_survival():
    plain = tiny_model().learn()
    model = tiny_model(extensions=[BestPhase(tasks=[], survival=True, survival_starts=3)])
    records = []
    while not model.trainer.done:
        records.append(model.trainer.run_iteration())
    assert_same_weights(policy_weights(plain), policy_weights(model))  # measuring changes no training
    ends = [r.extension_scalars for r in records if "best_phase/score" in r.extension_scalars]
    assert len(ends) == 2
    best = model.trainer.extensions[0]
    assert isinstance(best, BestPhase) and best.survival_only
    for e in ends:
        levels = [e["best_phase/survival_level_2"], e["best_phase/survival_level_3"]]
        assert all(0.0 <= v <= 1.0 for v in levels)
        assert e["best_phase/score"] == pytest.approx(sum(levels) / 2)
        assert e["best_phase/survival"] == e["best_phase/survival_level_3"]
    # the run ends with the chosen phase's weights: measured again from the same starts, its survival
    chosen = ends[int(ends[-1]["best_phase/best_phase"]) - 3]
    assert best.level_survival(model.trainer, 2) == chosen["best_phase/survival_level_2"]
    assert best.level_survival(model.trainer, 3) == chosen["best_phase/survival_level_3"]


def test_survival_alone_needs_no_planner_tasks():
    """Pendulum has no planner tasks and never terminates: every level survives, and the score says so."""
    model = tiny_model("Pendulum-v1", extensions=[BestPhase(tasks=[], survival=True, survival_starts=2)])
    records = []
    while not model.trainer.done:
        records.append(model.trainer.run_iteration())
    ends = [r.extension_scalars for r in records if "best_phase/score" in r.extension_scalars]
    assert [e["best_phase/score"] for e in ends] == [1.0, 1.0]
