# Timed faults (docs/FAULTS.md) on the Fig. 10 scenario (paper/fig10_virtual_tracking.yaml:
# Theorem 8, the bidirectional path 1 - 2 - 3 - 4 - 5 plus the virtual agent 0 -> every
# robot, formation along v1d = sqrt(2)/2, v2d = 0.2 sin t). `coopsim check` prints, for
# each interval between fault times, whether the remaining graph (with the virtual agent)
# keeps a spanning tree, i.e. whether the theorem still predicts agreement:
#  - faults[0], 5-10 s: robot 1's position sensor gets noise (std 0.2 units). The tree is
#    kept; the law runs on noisy poses, the record keeps the true ones.
#  - faults[1], 15-25 s: robot 5 leaves the network (sends and receives nothing). The
#    others still hear the virtual agent: tree kept, agreement predicted for them; robot
#    5 does not count in the metrics meanwhile, and rejoins the formation afterwards.
#  - faults[2], 30-33 s: robot 3 stops (motor failure, both modes). It stays in the
#    network, so the graph keeps its tree, but a robot that does not follow the law
#    voids the theorem: check says "?" for that interval.
#  - faults[3], 38-48 s: every link of the virtual agent goes down. The root is cut off:
#    no spanning tree (two independent leaders, 0 and the robots' path); check says
#    FAIL: tracking is no longer guaranteed. The robots run Theorem 7's rendezvous
#    meanwhile (the path among them is intact: they keep each other in formation and
#    move with the reference's inputs), but whatever offset they have from the desired
#    trajectory is not corrected until the links come back at 48 s.
# Times are physical time (s), whole control steps.
name: faults_link_and_robot
description: Fig. 10 with sensor noise, a leaf leaving, a robot stopping and the virtual agent cut off
problem: tracking
duration: 60.0
control_step: 0.01
agents:
  model: unicycle
  initial_poses: [[-10, -5, 0.1], [-5, 6, -0.2], [5, 25, 0.3], [15, 20, -0.5], [25, -10, 0]]
  formation: [[-6.7, 7.4], [-9.1, -4.1], [1.0, -9.9], [9.8, -2.1], [5.0, 8.7]]
graph:
  family: path
virtual_agent:
  to: all
  weight: 1.0
controller:
  alpha: [5.0]
reference:
  v1d: sqrt(2)/2
  v2d: 0.2*sin(t)
  pose0: [6.0, 7.2, 0.0]
faults:
  - {kind: pose_noise, at: 5.0, until: 10.0, robots: [1], value: 0.2}
  - {kind: leave, at: 15.0, until: 25.0, robots: [5]}
  - {kind: stop, at: 30.0, until: 33.0, robots: [3]}
  - {kind: link_down, at: 38.0, until: 48.0, links: [[0, 1], [0, 2], [0, 3], [0, 4], [0, 5]]}
