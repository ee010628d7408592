# Table of contents (sphinx-external-toc, jb-book format).
# tests/test_book.py checks that every file listed here exists and that every
# page under book/ is listed.
format: jb-book
root: intro
parts:
  - caption: Modeling
    chapters:
      - file: modeling/index
      - file: modeling/panda-in-pybullet
      - file: modeling/euler-lagrange-sympy
      - file: modeling/learning-gravity
      - file: modeling/learning-mass
      - file: modeling/friction
  - caption: Perception & Planning
    chapters:
      - file: perception-planning/index
      - file: perception-planning/kalman-filtering-joints
      - file: perception-planning/finding-the-object
      - file: perception-planning/kinematics-and-ik
      - file: perception-planning/rrt-and-trajectories
  - caption: Control
    chapters:
      - file: control/index
      - file: control/lyapunov-design
      - file: control/adaptive-payload
  - caption: Integration
    chapters:
      - file: integration/index
      - file: integration/pick-and-place
      - file: integration/experiments
      - file: integration/faults
      - file: integration/real-arm
  - caption: Appendix
    chapters:
      - file: appendix/proposal-corrections
      - file: appendix/notation
      - file: appendix/glossary
      - file: appendix/api
        sections:
          - file: appendix/api/robot
          - file: appendix/api/rigid-body
          - file: appendix/api/analytic-ik
          - file: appendix/api/kinematics
          - file: appendix/api/landmark
          - file: appendix/api/dynamics
          - file: appendix/api/friction
          - file: appendix/api/weighing
          - file: appendix/api/symbolic
          - file: appendix/api/two-link
          - file: appendix/api/lyapunov
          - file: appendix/api/sim
          - file: appendix/api/learning-data
          - file: appendix/api/learning-experiments
          - file: appendix/api/learning-rest
          - file: appendix/api/learning-gravity-experiment
          - file: appendix/api/learning-acceleration
          - file: appendix/api/learning-mass-experiment
          - file: appendix/api/learning-friction-experiment
          - file: appendix/api/learning-truth
          - file: appendix/api/learning-networks
          - file: appendix/api/learning-training
          - file: appendix/api/learning-checkpoints
          - file: appendix/api/learning-inference
          - file: appendix/api/learning-least-squares
          - file: appendix/api/learning-pretrained
          - file: appendix/api/learning-ensemble
          - file: appendix/api/perception
          - file: appendix/api/consistency
          - file: appendix/api/estimation
          - file: appendix/api/filter-trials
          - file: appendix/api/joint-ekf
          - file: appendix/api/collision
          - file: appendix/api/planning
          - file: appendix/api/trajectory
          - file: appendix/api/control
          - file: appendix/api/loop
          - file: appendix/api/franka
          - file: appendix/api/protocol-sim
          - file: appendix/api/skills
          - file: appendix/api/task
          - file: appendix/api/viz
          - file: appendix/api/style
          - file: appendix/api/diagrams
          - file: appendix/api/check
          - file: appendix/api/errors
          - file: appendix/api/provenance
      - file: appendix/provenance
      - file: appendix/bibliography
