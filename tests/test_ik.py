import numpy as np

from hybridmp.ik import solve_ik


def test_ik_reaches_reachable_points(widowx, rng):
    targets = widowx.task_position(widowx.random_configurations(5, rng))
    for t in targets:
        sols = solve_ik(widowx, t, rng)
        assert len(sols) > 0
        assert np.all(np.linalg.norm(widowx.task_position(sols) - t, axis=1) < 1e-4)
        assert np.all(widowx.within_limits(sols))


def test_ik_finds_nothing_out_of_reach(widowx, rng):
    assert len(solve_ik(widowx, np.array([2.0, 0.3]), rng)) == 0


def test_ik_planar2(planar2, rng):
    t = planar2.task_position(np.array([0.3, -0.5]))
    sols = solve_ik(planar2, t, rng)
    assert len(sols) >= 1  # elbow up and/or elbow down
    assert np.all(np.linalg.norm(planar2.task_position(sols) - t, axis=1) < 1e-4)


def test_ik_solutions_are_distinct(widowx, rng):
    t = widowx.task_position(widowx.random_configurations(1, rng))[0]
    sols = solve_ik(widowx, t, rng)
    assert len(sols) >= 2
    gaps = np.linalg.norm(sols[:, None] - sols[None], axis=-1) + np.eye(len(sols))
    assert gaps.min() > 1e-3


def test_the_compiled_iterations_take_the_numpy_steps(widowx, planar2):
    """The compiled damped least squares (revolute chains) finds the same solutions as the
    batched numpy iterations from the same seeds, to rounding."""
    import numpy as np

    from hybridmp.ik import _compiled_chain, solve_ik

    for robot in (widowx, planar2):
        assert _compiled_chain(robot) is not None
        targets = robot.task_position(robot.random_configurations(8, np.random.default_rng(1)))
        for t in targets:
            compiled = solve_ik(robot, t, np.random.default_rng(5))
            robot._ik_chain = None  # the numpy iterations
            try:
                plain = solve_ik(robot, t, np.random.default_rng(5))
            finally:
                del robot.__dict__["_ik_chain"]
            assert len(compiled) == len(plain) > 0
            np.testing.assert_allclose(compiled, plain, rtol=0, atol=1e-9)
