# Three relocations while polishing, like the paper's Fig. 8: the operator grabs the tool (a hand-like
# spring on link 7), lifts it 1.5 cm off the plate and carries it 6 cm to a new zone at 0.1 m/s, holds
# it there, and lets go; the agents hand the pushed axes to AC, the robot follows, and the job
# presses down and polishes on where the tool was left. The zones stay on the 30 cm plate for a first
# zone up to 2 cm off its centre (job.eval.polish_zone_offset).
name: relocate3
segments:
  - {kind: spring, start_s: 6.0, duration_s: 1.6, move_s: 0.6, offset: [0.0, 0.06, 0.015],
     stiffness: 300.0, max_force: 30.0}
  - {kind: spring, start_s: 14.0, duration_s: 1.6, move_s: 0.6, offset: [-0.06, 0.0, 0.015],
     stiffness: 300.0, max_force: 30.0}
  - {kind: spring, start_s: 22.0, duration_s: 1.8, move_s: 0.85, offset: [0.06, -0.06, 0.015],
     stiffness: 300.0, max_force: 30.0}
