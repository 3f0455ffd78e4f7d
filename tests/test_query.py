"""hybridmp.query: the checks a query passes before anything is planned (real robot, real FCL)."""

import numpy as np
import pytest

from hybridmp.errors import (
    CollisionError,
    InvalidConfigurationError,
    InvalidOptionError,
    JointLimitError,
)
from hybridmp.goals import EndEffectorGoal
from hybridmp.ik import IKOptions
from hybridmp.query import (
    check_configuration,
    check_query,
    check_timeout,
    indexed,
    valid_goal_configurations,
)
from hybridmp.scenarios import sample_queries


def test_joint_goal_query(widowx, hard_world):
    q = sample_queries(hard_world, 1, np.random.default_rng(0))[0]
    query = check_query(widowx, hard_world, list(q.start), q.goal_config)
    assert query.start.dtype == float and np.array_equal(query.start, q.start)
    assert np.array_equal(query.goal_config, q.goal_config)
    assert np.allclose(query.target, widowx.task_position(q.goal_config))
    assert query.tolerance is None and not query.at_goal
    assert check_query(widowx, hard_world, q.start, q.start).at_goal


def test_end_effector_goal_query(widowx, hard_world):
    q = sample_queries(hard_world, 1, np.random.default_rng(1))[0]
    here = widowx.task_position(q.start)
    near = check_query(widowx, hard_world, q.start, EndEffectorGoal(here + 0.005, tolerance=0.01))
    assert near.at_goal and near.goal_config is None and near.tolerance == 0.01
    far = check_query(widowx, hard_world, q.start, EndEffectorGoal(widowx.task_position(q.goal_config)))
    assert not far.at_goal
    with pytest.raises(InvalidConfigurationError, match=r"shape \(2,\)"):
        check_query(widowx, hard_world, q.start, EndEffectorGoal((0.1, 0.2, 0.3)))


def test_configuration_checks_name_the_side(widowx, hard_world):
    q = sample_queries(hard_world, 1, np.random.default_rng(2))[0]
    bad = q.goal_config.copy()
    bad[0] = widowx.upper[0] + 0.1
    with pytest.raises(JointLimitError, match=f"goal configuration.*{widowx.joint_names[0]}"):
        check_query(widowx, hard_world, q.start, bad)
    with pytest.raises(InvalidConfigurationError, match="start"):
        check_configuration(widowx, hard_world, [0.0, 0.0], "start")
    down = np.zeros(widowx.dof)
    down[1] = widowx.upper[1]  # the shoulder at its limit: the arm lies on the floor
    assert not hard_world.is_valid(down)
    with pytest.raises(CollisionError, match="start configuration .* is in collision"):
        check_configuration(widowx, hard_world, down, "start")


def test_valid_goal_configurations_are_valid_and_ordered(widowx, hard_world):
    q = sample_queries(hard_world, 1, np.random.default_rng(3))[0]
    goal = EndEffectorGoal(widowx.task_position(q.goal_config))
    query = check_query(widowx, hard_world, q.start, goal)
    sols = valid_goal_configurations(widowx, hard_world, goal, seed=0, ik_options=IKOptions(), count=5,
                                     near=q.start, query=query)
    assert 1 <= len(sols) <= 5 and query.ik is not None
    assert all(hard_world.is_valid(s) and goal.distance(widowx.task_position(s)) <= goal.tolerance for s in sols)
    d = np.linalg.norm(sols - q.start, axis=1)
    assert np.all(np.diff(d) >= 0)
    again = valid_goal_configurations(widowx, hard_world, goal, seed=0, ik_options=IKOptions(), count=5,
                                      near=q.start, query=query)  # reuses the query's IK
    assert np.array_equal(sols, again)


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), "soon", None])
def test_check_timeout_rejects(bad):
    with pytest.raises(InvalidOptionError, match="timeout"):
        check_timeout(bad)


def test_check_timeout_accepts():
    assert check_timeout(2.5) == 2.5 and check_timeout(1) == 1.0


def test_indexed_keeps_type_and_payload():
    exc = CollisionError("start configuration is in collision", ["contact"])
    out = indexed(exc, 3)
    assert type(out) is CollisionError and str(out).startswith("query 3: start configuration")
    assert out.args[1:] == exc.args[1:]


def test_loose_inputs_are_refused_with_the_right_hint(widowx, hard_world):
    for bad in ("5", b"5", True, None, [5]):
        with pytest.raises(InvalidOptionError, match="timeout must be a number of seconds"):
            check_timeout(bad)
    assert check_timeout(np.float32(2.5)) == 2.5 and check_timeout(3) == 3.0
    with pytest.raises(InvalidConfigurationError, match=r"EndEffectorGoal\(\(x, z\)\)"):
        check_query(widowx, hard_world, np.zeros(4), (0.25, 0.25))
    with pytest.raises(InvalidConfigurationError, match="shape"):
        check_query(widowx, hard_world, np.zeros(4), (0.25, 0.25, 0.1))


def test_a_corrupt_or_foreign_policy_file_is_named_without_torchs_advice(tmp_path):
    import collections

    import torch

    import hybridmp as hm
    from hybridmp.networks import load_policy

    corrupt = tmp_path / "corrupt.pt"
    torch.save({"format": "hybridmp.policy/1", "w": torch.zeros(1000)}, corrupt)
    corrupt.write_bytes(corrupt.read_bytes()[:2000])  # truncated
    foreign = tmp_path / "foreign.pt"
    torch.save({"net": collections.OrderedDict(a=1), "obj": np.arange(3)}, foreign)  # numpy: not plain tensors
    for path, what in ((corrupt, "truncated or corrupt"), (foreign, "Python objects")):
        with pytest.raises(hm.PolicyFileError) as info:
            load_policy(path)
        text = str(info.value)
        assert str(path) in text and what in text
        assert "weights_only" not in text and "file an issue" not in text.lower()
