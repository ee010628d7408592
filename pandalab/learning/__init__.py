"""Learning the Panda's dynamics from experiments a real robot could run.

* :mod:`pandalab.learning.data`: the datasets the experiments produce.
* :mod:`pandalab.learning.experiments`: PD-to-rest gravity samples and mass-matrix
  probes in :class:`~pandalab.sim.PandaSim`, with and without friction.
* :mod:`pandalab.learning.networks`: G-hat (an MLP), M-hat (SPD by construction),
  C-hat by automatic differentiation, training and checkpoints.
* :mod:`pandalab.learning.least_squares`: the classical baseline, G = Y_g(q) theta.
"""
