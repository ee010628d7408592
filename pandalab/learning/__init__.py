"""Learning the Panda's dynamics from experiments a real robot could run.

* :mod:`pandalab.learning.data`: the datasets the experiments produce.
* :mod:`pandalab.learning.experiments`: PD-to-rest gravity samples and mass-matrix
  probes in :class:`~pandalab.sim.PandaSim`, with and without friction. It gathers
  :mod:`~pandalab.learning.rest`, :mod:`~pandalab.learning.gravity_experiment`,
  :mod:`~pandalab.learning.acceleration`, :mod:`~pandalab.learning.mass_experiment`,
  :mod:`~pandalab.learning.friction_experiment` and :mod:`~pandalab.learning.truth`.
* :mod:`pandalab.learning.networks`: G-hat and M-hat (SPD by construction), C-hat from
  M-hat's exact derivative, and :class:`~pandalab.learning.networks.LearnedModel`.
* :mod:`pandalab.learning.training` and :mod:`pandalab.learning.checkpoints`: fitting
  the networks, and saving and loading them.
* :mod:`pandalab.learning.inference`: the kinematic networks in numpy at one
  configuration, as the control loop queries them.
* :mod:`pandalab.learning.least_squares`: the classical baseline, G = Y_g(q) theta.
* :mod:`pandalab.learning.pretrained`: the shipped learned model.
* :mod:`pandalab.learning.ensemble`: the model beside bootstrap members of it, whose
  disagreement says where it is unsure.
"""
