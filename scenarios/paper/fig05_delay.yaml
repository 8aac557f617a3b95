# Section VI-A, Fig. 5: the Fig. 4 case with communication delay tau = 0.1 s, Theorem 5.
#
# Same graph as fig04 (bidirectional path, unit weights; Fig. 3 is missing from the
# scan): its Laplacian eigenvalues 0, 0.382, 1.382, 2.618, 3.618 are distinct and real
# (Assumption 4) and gamma = 0.3 < lambda2 = 0.382. With lambda_max = 3.618, eq. (31)
# gives tau* = 0.371 s (run 'coopsim check' on this file), so tau = 0.1 s < tau*.
# Only the relative information (q1, x2 of both ends of a link) is delayed (eqs. 29-30);
# the delay is 10 control steps.
name: fig05_delay
description: Theorem 5, fixed path graph, delay 0.1 s
problem: stationary
duration: 80.0
control_step: 0.01
agents:
  model: unicycle
  initial_poses: [[-10, -5, 0.1], [-5, 6, -0.2], [5, 25, 0.3], [15, 20, -0.5], [25, -10, 0]]
  formation: [[-6.7, 7.4], [-9.1, -4.1], [1.0, -9.9], [9.8, -2.1], [5.0, 8.7]]
graph:
  family: path
controller:
  gamma: 0.3
  beta: 1.0
  mu: [-0.325]
comms:
  delay: 0.1
physics:
  # Scale 0.4 m per unit (the default is 0.1): the paper's agents are points, and a
  # Problem 1 law brings its robots together on parallel lanes, one lane per formation
  # offset, along the common heading q1 converges to; robots on neighbouring lanes pass each
  # other while x2 reaches consensus. For the heading these runs converge to, two lanes are
  # about 1 unit apart, so at 0.1 m/unit the safety filter (D = 0.226 m = 2.3 units) has
  # to push one robot off its lane at t ~ 30 s, when the sigma-process gain e^{gamma t} is
  # ~8000 and u1 = eta can no longer steer it back: the law runs away. From 0.35 m/unit on
  # (D < 0.65 units) the lanes clear the robots; 0.35-0.8 all complete behind the filter,
  # 0.4 in every mode (README, "Physics").
  scale: 0.4
