r"""The Panda as a Pinocchio model: the rigid-body algorithms behind kinematics and dynamics.

`Pinocchio <https://stack-of-tasks.github.io/pinocchio/>`_ (Carpentier et al.,
2019) is the field's library of rigid-body algorithms: recursive Newton-Euler
for :math:`\tau = M\ddot q + C\dot q + G`, the composite rigid-body algorithm for
:math:`M`, the articulated-body algorithm for :math:`\ddot q`, frame Jacobians and
their time derivatives. It is built here from the same URDF as the simulator
(:func:`pandalab.robot.urdf_text`), so what the model predicts and what PyBullet
integrates are one set of parameters; ``tests/test_rigid_body.py`` checks the
two against each other.

Two conventions of the simulator carry over:

* the fingers are locked at one opening (PyBullet treats them as rigidly attached
  for the arm's dynamics), so the models here have the seven arm joints only;
* a payload is a point mass at the grasp point, ``panda_grasptarget``.

:mod:`pandalab.kinematics` and :mod:`pandalab.dynamics` are the public API; this
module only builds the models they evaluate.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin

from pandalab import robot

FRAME_NAMES = {
    **{f"link{i}": f"panda_link{i}" for i in range(1, robot.N_JOINTS + 1)},
    "flange": "panda_link8",
    "hand": "panda_hand",
    "grasp": "panda_grasptarget",
    "camera": "pandalab_camera",
}
"""pandalab's frame names (:data:`pandalab.kinematics.FRAMES`) and the model's."""


@functools.cache
def _urdf_model() -> pin.Model:
    """The whole URDF: seven arm joints and two finger joints."""
    return pin.buildModelFromXML(robot.urdf_text())


@functools.cache
def arm_model(finger_opening: float = robot.FINGER_OPENING_MAX) -> pin.Model:
    """The arm with the fingers locked at ``finger_opening`` [m] and the camera frame.

    Seven joints, ``q`` in the order of :data:`pandalab.robot.JOINT_NAMES`;
    gravity :data:`pandalab.robot.GRAVITY`. Cached: treat the model as read-only
    (:func:`with_point_mass` returns a modified copy).
    """
    full = _urdf_model()
    locked = [full.getJointId(name) for name in robot.FINGER_JOINT_NAMES]
    q_locked = pin.neutral(full)
    q_locked[robot.N_JOINTS:] = finger_opening
    model = pin.buildReducedModel(full, locked, q_locked)
    model.gravity.linear = robot.GRAVITY
    hand = model.frames[model.getFrameId("panda_hand")]
    camera = hand.placement * pin.SE3(robot.T_HAND_CAMERA)
    model.addFrame(pin.Frame(FRAME_NAMES["camera"], hand.parentJoint,
                             model.getFrameId("panda_hand"), camera, pin.FrameType.OP_FRAME))
    return model


def _point_mass(model: pin.Model, mass: float) -> tuple[int, pin.Inertia]:
    """The joint that carries the grasp point and a point ``mass`` there, in its frame."""
    grasp = model.frames[model.getFrameId(FRAME_NAMES["grasp"])]
    inertia = pin.Inertia(mass, grasp.placement.translation, np.zeros((3, 3)))
    return grasp.parentJoint, inertia


def with_point_mass(model: pin.Model, mass: float) -> pin.Model:
    """A copy of ``model`` carrying ``mass`` [kg] more at the grasp point."""
    loaded = pin.Model(model)
    joint, inertia = _point_mass(loaded, mass)
    loaded.inertias[joint] = loaded.inertias[joint] + inertia
    return loaded


def point_mass_only(model: pin.Model, mass: float = 1.0) -> pin.Model:
    r"""``model``'s kinematics with massless links and ``mass`` [kg] at the grasp point.

    Its inverse dynamics is what the point mass alone adds to the torque,
    :math:`m J_p^\top (J_p \ddot q + \dot J_p \dot q - g)`: the payload regressor
    of the adaptive law at ``mass = 1``, in one evaluation and without the
    cancellation of a difference of two full models.
    """
    bare = pin.Model(model)
    for j in range(bare.njoints):
        bare.inertias[j] = pin.Inertia.Zero()
    joint, inertia = _point_mass(bare, mass)
    bare.inertias[joint] = inertia
    return bare


def without_gravity(model: pin.Model) -> pin.Model:
    r"""A copy of ``model`` in zero gravity: its inverse dynamics at :math:`\ddot q = 0`
    is the velocity term :math:`c(q, \dot q) = C(q, \dot q)\dot q` in one evaluation."""
    free = pin.Model(model)
    free.gravity.linear = np.zeros(3)
    return free


def frame_id(model: pin.Model, frame: str) -> int:
    """Index in ``model`` of one of pandalab's frame names (:data:`FRAME_NAMES`)."""
    return model.getFrameId(FRAME_NAMES[frame])
