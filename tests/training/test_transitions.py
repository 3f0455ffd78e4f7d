"""The reward model's transitions: the vision workspace family comes from its own
``workspace_seed``, never from the experiment seed (real robot and workspaces, no mocks)."""

from __future__ import annotations

import inspect
from dataclasses import replace

import pytest

from hybridmp.scenarios import scenario_workspaces, vision_workspaces
from training import transitions
from training.reward_model import RewardModelConfig


def test_world_list_takes_the_workspace_seed_by_name_only(widowx):
    params = inspect.signature(transitions.world_list).parameters
    assert "seed" not in params and params["workspace_seed"].kind is inspect.Parameter.KEYWORD_ONLY
    assert params["workspace_seed"].default == 0
    with pytest.raises(TypeError):
        transitions.world_list(widowx, "simple", 3)  # an experiment seed cannot slip in by position
    worlds, images, n_train = transitions.world_list(widowx, "hard", workspace_seed=5)
    assert len(worlds) == 1 and n_train == 1 and images.shape == (1, 55, 111) and len(worlds[0].obstacles) == 3


def test_reward_model_family_is_independent_of_the_experiment_seed(widowx, tmp_path):
    a = RewardModelConfig(scenario="vision", seed=0)
    b = RewardModelConfig(scenario="vision", seed=7)
    assert a.workspace_seed == b.workspace_seed == 0
    # the collected-transition cache tells families apart (and experiment seeds, which drive sampling)
    assert transitions.data_path(tmp_path, a, widowx) != transitions.data_path(tmp_path, replace(a, workspace_seed=1),
                                                                                widowx)
    assert transitions._metadata(b, widowx)["settings"]["workspace_seed"] == 0
    # the family scenario_worlds builds from: workspace_seed's, whatever the experiment seed
    first = [w.params for w in vision_workspaces(3, seed=0, robot=widowx)]
    assert [w.params for w in scenario_workspaces("vision", robot=widowx, workspace_seed=b.workspace_seed)[:3]] == first
    assert [w.params for w in vision_workspaces(3, seed=b.seed, robot=widowx)] != first


def test_scenario_workspaces_is_cached_and_copied(widowx):
    one = scenario_workspaces("vision", robot=widowx)
    two = scenario_workspaces("vision", robot=widowx)
    assert one is not two and len(one) == 1000 and all(x is y for x, y in zip(one, two))
    one.clear()
    assert len(scenario_workspaces("vision", robot=widowx)) == 1000
