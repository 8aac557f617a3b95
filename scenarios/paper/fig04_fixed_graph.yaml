# Section VI-A, Fig. 4: formation control on a fixed digraph, Theorem 1.
#
# The paper's Fig. 3 (the digraph G) is missing from the scan. We use the
# bidirectional path 1 - 2 - 3 - 4 - 5 with unit weights (b_jl = 1, as in the paper):
#  - it has a spanning tree (Assumption 1);
#  - its Laplacian eigenvalues 2 - 2 cos(k pi / 5) = 0, 0.382, 1.382, 2.618, 3.618 are
#    distinct and real, so the same graph also satisfies Assumption 4 for the delayed
#    run of Fig. 5 (Theorem 5);
#  - Re lambda2 = 0.382 > gamma = 0.3, as Theorem 1 requires.
# Parameters as printed: b = 1, gamma = 0.3, mu_3 = -1.3/4, beta = 1. Note that then
# Omega = gamma + beta mu_3 = -0.025: Hurwitz, but slow (time constant 40 s), which
# is why the run lasts 80 s and the last part of the convergence is slow.
name: fig04_fixed_graph
description: Theorem 1, fixed bidirectional path graph, paper initial poses and formation
problem: stationary
duration: 80.0
control_step: 0.01
agents:
  model: unicycle
  initial_poses: [[-10, -5, 0.1], [-5, 6, -0.2], [5, 25, 0.3], [15, 20, -0.5], [25, -10, 0]]
  formation: [[-6.7, 7.4], [-9.1, -4.1], [1.0, -9.9], [9.8, -2.1], [5.0, 8.7]]
graph:
  family: path
  weights: 1.0
controller:
  gamma: 0.3
  beta: 1.0
  mu: [-0.325]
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
