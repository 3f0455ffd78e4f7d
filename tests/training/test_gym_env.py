"""The gymnasium front ends (training/gym_env.py): gymnasium's env checker, seeding, options,
the vector env's autoreset modes, and bad input."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

from hybridmp.scenarios import IMAGE_SHAPE, Workspace, is_challenging, vision_workspaces
from training.env import FREE, EnvConfig
from training.gym_env import ENV_ID, MotionPlanningEnv, MotionPlanningVectorEnv, register_envs


@pytest.fixture(scope="module")
def vision4(widowx) -> list[Workspace]:
    return vision_workspaces(4, seed=1, robot=widowx)


def _strict_check(env, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every gymnasium warning fails the test
        check_env(env, **kw)


@pytest.mark.parametrize("scenario", ["simple", "hard"])
def test_check_env_fixed_workspaces(widowx, scenario):
    env = MotionPlanningEnv(scenario, robot=widowx, seed=0)
    _strict_check(env, skip_render_check=True)
    assert env.observation_space.shape == (6,) and env.observation_space.dtype == np.float32
    np.testing.assert_array_equal(env.observation_space.low[2:], widowx.lower.astype(np.float32))
    np.testing.assert_array_equal(env.observation_space.high[2:], widowx.upper.astype(np.float32))
    assert env.action_space.shape == (4,) and np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)


@pytest.mark.parametrize("image", [True, False])
def test_check_env_vision(widowx, vision4, image):
    env = MotionPlanningEnv("vision", robot=widowx, workspaces=vision4, image=image, seed=0)
    _strict_check(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    if image:
        assert isinstance(env.observation_space, gymnasium.spaces.Dict)
        assert obs["image"].shape == IMAGE_SHAPE and obs["image"].dtype == np.float32
        np.testing.assert_array_equal(obs["image"], vision4[info["workspace"]].image())
        assert obs["state"].shape == (6,)
    else:
        assert obs.shape == (6,)


def test_registered_env_passes_check_env_and_register_is_idempotent():
    register_envs()
    register_envs()
    assert ENV_ID in gymnasium.registry
    env = gymnasium.make(ENV_ID, scenario="simple")
    assert isinstance(env.unwrapped, MotionPlanningEnv)
    _strict_check(env.unwrapped)  # with a spec: also the render-mode and close checks
    vec = gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", scenario="hard")
    assert isinstance(vec, MotionPlanningVectorEnv) and vec.num_envs == 3
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (3, 6)


def _rollout(env, seed, steps=15):
    obs, info = env.reset(seed=seed)
    out = [obs.copy()]
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs, rew, term, trunc, _ = env.step(rng.uniform(-1, 1, 4))
        out.append(np.append(obs, rew))
        if term or trunc:
            break
    return info, out


def test_seeded_resets_are_reproducible(widowx):
    a, b = MotionPlanningEnv("hard", robot=widowx), MotionPlanningEnv("hard", robot=widowx)
    ia, ra = _rollout(a, 7)
    _rollout(a, 99)  # unrelated episodes in between must not matter
    ia2, ra2 = _rollout(a, 7)
    ib, rb = _rollout(b, 7)
    for x, y, z in zip(ra, ra2, rb):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    assert ia == ia2 == ib
    assert not np.array_equal(_rollout(a, 8)[1][0], ra[0])
    # the constructor seed makes even the first unseeded reset reproducible
    o1, _ = MotionPlanningEnv("hard", robot=widowx, seed=5).reset()
    o2, _ = MotionPlanningEnv("hard", robot=widowx, seed=5).reset()
    np.testing.assert_array_equal(o1, o2)


def test_reset_draws_challenging_valid_queries(widowx, hard_world):
    env = MotionPlanningEnv("hard", robot=widowx, seed=0)
    centers = env.workspaces[0].obstacle_centers
    starts = []
    for _ in range(20):
        obs, _ = env.reset()
        q = env.joints
        np.testing.assert_array_equal(obs[2:], q.astype(np.float32))
        assert hard_world.is_valid(q)
        assert is_challenging(widowx.task_position(q), env.goal, centers)
        starts.append(q)
    assert len({tuple(s) for s in starts}) == 20


def test_vision_resets_spread_over_the_workspaces(widowx, vision4):
    env = MotionPlanningEnv("vision", robot=widowx, workspaces=vision4, seed=0)
    seen = {env.reset()[1]["workspace"] for _ in range(40)}
    assert seen == {0, 1, 2, 3}
    _obs, info = env.reset(options={"workspace": 2})
    assert info["workspace"] == 2 and env.batch.workspace[0] == 2


def test_reset_options_set_the_episode(widowx, hard_world):
    env = MotionPlanningEnv("hard", robot=widowx, config=EnvConfig(max_steps=9))
    q0 = np.array([0.1, -0.2, 0.3, 0.4])
    assert hard_world.is_valid(q0)
    goal = np.array([0.2, 0.25])
    obs, info = env.reset(seed=1, options={"start": q0, "goal": goal, "expert_steps": 4})
    np.testing.assert_array_equal(obs, np.concatenate([goal, q0]).astype(np.float32))
    assert info == {"workspace": 0, "step_cap": 6}
    _obs, info = env.reset(options={"start": q0, "goal": goal})
    assert info["step_cap"] == 9


@pytest.mark.parametrize("options", [
    {"start": [0.1, -0.2, 0.3]},                                    # no goal, wrong shape
    {"start": [0.1, -0.2, 0.3, 0.4], "goal": [0.2]},                # goal of the wrong size
    {"start": [0.1, -0.2, 0.3, 9.0], "goal": [0.2, 0.25]},          # outside the joint limits
    {"start": [0.1, -0.2, 0.3, np.nan], "goal": [0.2, 0.25]},
    {"start": [0.1, -0.2, 0.3, 0.4], "goal": [3.0, 0.25]},          # outside the task bounds
    {"goal": [0.2, 0.25]},                                          # goal without start
    {"workspace": 1},                                               # no such workspace
    {"strat": [0.1, -0.2, 0.3, 0.4]},                               # typo
])
def test_bad_reset_options_raise(widowx, options):
    env = MotionPlanningEnv("hard", robot=widowx)
    with pytest.raises(ValueError):
        env.reset(seed=0, options=options)


def test_start_in_collision_raises(widowx, hard_world):
    rng = np.random.default_rng(0)
    q = widowx.random_configurations(500, rng)
    bad = q[~hard_world.is_valid_batch(q)][0]
    env = MotionPlanningEnv("hard", robot=widowx)
    with pytest.raises(ValueError, match="collision"):
        env.reset(seed=0, options={"start": bad, "goal": [0.2, 0.25]})


@pytest.mark.parametrize("action", [np.zeros(3), np.zeros(5), np.zeros((1, 4)), np.array([0.1, np.nan, 0, 0]),
                                    np.array([np.inf, 0, 0, 0]), "left"])
def test_bad_actions_raise(widowx, action):
    env = MotionPlanningEnv("hard", robot=widowx)
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(action)
    env.step(np.zeros(4))  # the env is still usable


def test_step_before_reset_raises(widowx):
    with pytest.raises(RuntimeError):
        MotionPlanningEnv("hard", robot=widowx).step(np.zeros(4))
    with pytest.raises(RuntimeError):
        MotionPlanningVectorEnv(2, "hard", robot=widowx).step(np.zeros((2, 4)))


def test_step_info_and_types(widowx):
    env = MotionPlanningEnv("hard", robot=widowx)
    env.reset(seed=0)
    obs, rew, term, trunc, info = env.step(np.array([0.5, 0.5, 0.5, 0.5], np.float32))
    assert type(rew) is float and type(term) is bool and type(trunc) is bool
    assert info["class"] in ("free", "goal", "collision")
    assert info["transition_class"] in (0, 1, 2) and env.observation_space.contains(obs)


# ------------------------------------------------------------------ vector env
def _queries_options(env, seed):
    """Reset options for every row of a vector env from a single env's seeded draws."""
    single = MotionPlanningEnv("hard", robot=env.robot, config=env.config, seed=seed)
    starts, goals = [], []
    for _ in range(env.num_envs):
        single.reset()
        starts.append(single.joints)
        goals.append(single.goal)
    return {"start": np.array(starts), "goal": np.array(goals)}


def test_vector_env_spaces_and_reproducible_reset(widowx):
    env = MotionPlanningVectorEnv(5, "hard", robot=widowx)
    assert env.single_observation_space.shape == (6,) and env.observation_space.shape == (5, 6)
    assert env.single_action_space.shape == (4,) and env.action_space.shape == (5, 4)
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    o1, _i1 = env.reset(seed=3)
    o2, _i2 = env.reset(seed=3)
    np.testing.assert_array_equal(o1, o2)
    assert len({tuple(r) for r in o1}) == 5  # five different queries
    assert env.observation_space.contains(o1)
    o3, _ = MotionPlanningVectorEnv(5, "hard", robot=widowx, seed=3).reset()
    assert not np.array_equal(o3, MotionPlanningVectorEnv(5, "hard", robot=widowx, seed=4).reset()[0])


def test_vector_env_matches_single_envs(widowx):
    n, rng = 6, np.random.default_rng(0)
    vec = MotionPlanningVectorEnv(n, "hard", robot=widowx, config=EnvConfig(max_steps=25))
    opts = _queries_options(vec, seed=11)
    obs, _ = vec.reset(seed=0, options=opts)
    singles = [MotionPlanningEnv("hard", robot=widowx, config=EnvConfig(max_steps=25)) for _ in range(n)]
    for i, e in enumerate(singles):
        o, _ = e.reset(seed=0, options={"start": opts["start"][i], "goal": opts["goal"][i]})
        np.testing.assert_array_equal(o, obs[i])
    done = np.zeros(n, bool)
    direction = rng.normal(size=(n, 4))
    for _ in range(25):
        a = direction + 0.3 * rng.normal(size=(n, 4))
        obs, rew, term, trunc, info = vec.step(a)
        for i, e in enumerate(singles):
            if done[i]:
                continue
            o, r, te, tr, inf = e.step(a[i])
            np.testing.assert_array_equal(o, obs[i])
            assert (r, te, tr, inf["transition_class"]) == (rew[i], term[i], trunc[i], info["transition_class"][i])
            done[i] = te or tr
        if done.all():
            break
    assert done.any()


def test_next_step_autoreset(widowx):
    n = 4
    env = MotionPlanningVectorEnv(n, "hard", robot=widowx, config=EnvConfig(max_steps=50))
    q = np.array([0.1, -0.2, 0.3, 0.4])
    opts = {"start": np.tile(q, (n, 1)), "goal": np.tile([0.2, 0.25], (n, 1)), "expert_steps": [1, 2, 3, 4]}
    _obs, info = env.reset(seed=0, options=opts)
    np.testing.assert_array_equal(info["step_cap"], [2, 3, 5, 6])
    zero = np.zeros((n, 4))
    history = []
    for _ in range(7):
        history.append(env.step(zero))
    # sub-env 0: truncated at step 2, reset at step 3 (reward 0, flags off), then a new episode
    _o, _r2, te2, tr2, _i = history[1]
    assert tr2.tolist() == [True, False, False, False] and not te2.any()
    o3, r3, te3, tr3, i3 = history[2]
    assert r3[0] == 0.0 and not te3[0] and not tr3[0] and not i3["_transition_class"][0]
    assert tr3.tolist() == [False, True, False, False] and r3[1] == -0.01
    assert not np.array_equal(o3[0], history[1][0][0])  # a fresh query
    assert i3["step_cap"][0] == 50  # drawn queries have no expert path: max_steps
    assert history[3][4]["_transition_class"][0] and history[3][1][0] != 0.0
    # each sub-env is reset exactly on the step after it finished
    ends = {i: [k for k, h in enumerate(history) if h[3][i] or h[2][i]] for i in range(n)}
    for i, ks in ends.items():
        for k in ks:
            if k + 1 < len(history):
                assert not history[k + 1][4]["_transition_class"][i]
    assert ends[2] == [4] and ends[3] == [5]


def test_same_step_autoreset(widowx):
    n = 3
    env = MotionPlanningVectorEnv(n, "hard", robot=widowx, autoreset_mode="SameStep")
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    q = np.array([0.1, -0.2, 0.3, 0.4])
    env.reset(seed=0, options={"start": np.tile(q, (n, 1)), "goal": np.tile([0.2, 0.25], (n, 1)),
                               "expert_steps": [1, 1, 2]})
    zero = np.zeros((n, 4))
    o1, _r, _te, tr1, i1 = env.step(zero)
    assert not tr1.any() and "final_obs" not in i1
    o2, r2, _te, tr2, i2 = env.step(zero)
    assert tr2.tolist() == [True, True, False]
    assert i2["_final_obs"].tolist() == [True, True, False] and i2["final_obs"][2] is None
    np.testing.assert_array_equal(i2["final_obs"][0], o1[0])  # zero actions: the last state
    assert not np.array_equal(o2[0], o1[0])  # already the next episode
    np.testing.assert_array_equal(o2[2], o1[2])
    assert r2.tolist() == [-0.01, -0.01, -0.01]
    assert env.batch.t.tolist() == [0, 0, 2]
    _o3, r3, _te, _tr, i3 = env.step(zero)
    assert i3["_transition_class"].all() and env.batch.t.tolist() == [1, 1, 0]
    assert i3["_final_obs"].tolist() == [False, False, True] and r3[2] == -0.01


def test_disabled_autoreset_and_reset_mask(widowx):
    n = 3
    env = MotionPlanningVectorEnv(n, "hard", robot=widowx, autoreset_mode=AutoresetMode.DISABLED)
    q = np.array([0.1, -0.2, 0.3, 0.4])
    obs0, _ = env.reset(seed=0, options={"start": np.tile(q, (n, 1)), "goal": np.tile([0.2, 0.25], (n, 1)),
                                         "expert_steps": [1, 4, 4]})
    zero = np.zeros((n, 4))
    env.step(zero)
    _o, _r, _te, tr, _i = env.step(zero)
    assert tr.tolist() == [True, False, False]
    _o, r, _te, tr, info = env.step(zero)  # sub-env 0 idles
    assert r[0] == 0.0 and not info["_transition_class"][0] and not tr[0]
    obs, info = env.reset(options={"reset_mask": np.array([True, False, False])})
    assert env.batch.t.tolist() == [0, 3, 3] and not env.batch.done.any()
    assert not np.array_equal(obs[0], obs0[0])
    np.testing.assert_array_equal(obs[1:], obs0[1:])  # zero actions: the others did not move
    with pytest.raises(ValueError):
        env.reset(options={"reset_mask": [1, 0, 0]})


def test_vector_env_vision_images_follow_the_workspace(widowx, vision4):
    env = MotionPlanningVectorEnv(8, "vision", robot=widowx, workspaces=vision4, image=True, seed=0)
    obs, info = env.reset()
    assert obs["state"].shape == (8, 6) and obs["image"].shape == (8, *IMAGE_SHAPE)
    assert env.observation_space.contains(obs)
    rng = np.random.default_rng(0)
    images = np.stack([w.image() for w in vision4])
    classes = []
    for _ in range(30):
        obs, _r, _te, _tr, info = env.step(rng.uniform(-1, 1, (8, 4)))
        np.testing.assert_array_equal(obs["image"], images[info["workspace"]])
        classes.extend(info["transition_class"][info["_transition_class"]])
    assert FREE in classes
    assert len(set(info["workspace"].tolist())) > 1


@pytest.mark.parametrize("actions", [np.zeros((3, 4)), np.zeros(16), np.zeros((4, 3)),
                                     np.where(np.eye(4, dtype=bool), np.nan, 0.0)])
def test_vector_env_bad_actions_raise(widowx, actions):
    env = MotionPlanningVectorEnv(4, "hard", robot=widowx)
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(actions)


def test_single_env_rejects_stepping_a_finished_episode(widowx):
    env = MotionPlanningEnv("hard", robot=widowx, config=EnvConfig(max_steps=1))
    env.reset(seed=0, options={"start": [0.1, -0.2, 0.3, 0.4], "goal": [0.2, 0.25]})
    assert env.step(np.zeros(4))[3] is True
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4))
    env.reset()
    env.step(np.zeros(4))


def test_rgb_array_rendering(widowx):
    register_envs()
    env = gymnasium.make(ENV_ID, scenario="hard", render_mode="rgb_array")
    assert env.unwrapped.render_mode == "rgb_array" and "rgb_array" in env.metadata["render_modes"]
    _strict_check(env.unwrapped)  # gymnasium's render checks included
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.shape == (352, 640, 3)
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 20  # a picture, not a blank frame
    env.action_space.seed(0)
    for _ in range(10):
        _obs, _r, terminated, truncated, _info = env.step(env.action_space.sample())
        if terminated or truncated:
            break
    later = env.render()
    assert later.shape == first.shape and np.mean(np.any(later != first, axis=-1)) > 0.001  # the arm moved
    with pytest.raises(ValueError, match="render_mode"):
        MotionPlanningEnv("hard", robot=widowx, render_mode="human")
    assert MotionPlanningEnv("hard", robot=widowx).render_mode is None
