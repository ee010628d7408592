"""The names other code relies on (the design's public entry points) still import
and keep their documented shapes, wherever the modules behind them have moved."""

import inspect

import numpy as np

import pandalab
from pandalab import (
    control,
    dynamics,
    estimation,
    kinematics,
    planning,
    robot,
    task,
    trajectory,
)
from pandalab.learning import pretrained
from pandalab.sim import PandaSim


def test_the_errors_import_from_the_package():
    assert issubclass(pandalab.IKError, pandalab.errors.PandalabError)
    assert issubclass(pandalab.PlanningError, pandalab.errors.PandalabError)


def test_the_simulator_model_and_kinematics_keep_their_shapes():
    with PandaSim(gui=False, dt=1e-3, friction=None, seed=None) as sim, \
            dynamics.PandaModel() as model:
        sim.reset(robot.Q_READY)
        sim.step(model.gravity(sim.q))
        reading = sim.read_joints()
        sim.set_payload(0.5)
        q, dq = sim.q, sim.dq
        assert q.shape == dq.shape == reading.q.shape == (7,)
        assert model.mass_matrix(q).shape == model.coriolis(q, dq).shape == (7, 7)
        for rate in (model.gravity(q), model.inverse_dynamics(q, dq, np.zeros(7)),
                     model.forward_dynamics(q, dq, np.zeros(7)), model.coriolis_vector(q, dq)):
            assert rate.shape == (7,)
    assert kinematics.fk(robot.Q_READY).shape == (4, 4)
    assert kinematics.jacobian(robot.Q_READY).shape == (6, 7)
    q = kinematics.ik(kinematics.fk(robot.Q_READY), q0=None)
    np.testing.assert_allclose(kinematics.fk(q), kinematics.fk(robot.Q_READY), atol=1e-4)
    assert robot.joint_limits().q_min.shape == (7,) and robot.urdf_path().exists()


def test_filter_controllers_planner_and_task_names():
    f = estimation.JointFilter(1e-3, 1e-3, model=None, q0=robot.Q_READY)
    f.predict(np.zeros(7))
    f.update(robot.Q_READY)
    assert f.q.shape == f.dq.shape == (7,) and f.P.shape[0] >= 14
    with dynamics.PandaModel() as model:
        control.ComputedTorque(model)
        control.AdaptiveController(model, 1e-3)
    assert control.run is not None and control.RunLog is not None
    assert set(inspect.signature(planning.rrt_connect).parameters) >= {
        "q_start", "q_goal", "is_free", "rng"}
    with planning.CollisionChecker(margin=0.01) as checker:
        checker.add_box((0.5, 0.1, 0.125), (0.3, 0.04, 0.25))
        assert checker.is_free(robot.Q_READY)      # the ready pose is above the wall
    assert trajectory.time_parameterize([robot.Q_READY, robot.Q_READY + 0.1]).duration > 0
    for name in ("WALL_CENTRE", "WALL_SIZE", "PHASES", "PickPlaceResult", "pick_and_place"):
        assert hasattr(task, name), name
    assert "log" in task.PickPlaceResult.__dataclass_fields__
    assert callable(pretrained.load)
