# The operator pulls the inserted peg out by hand, as in the paper's Fig. 7: half a second after the
# job reports the peg inserted, a hand grips the tool (a spring-damper on link 7 that also holds the
# tool's orientation), lifts it 5 cm straight up over one second, holds it, and lets go. The agents
# hand the pulled axes to AC and the robot follows; once the hand has let go, the job returns the peg
# to the approach pose under IK and inserts it again.
name: disengage
segments:
  - {kind: spring, on_phase: inserted, start_s: 0.5, duration_s: 2.0, move_s: 1.0,
     offset: [0.0, 0.0, 0.05], stiffness: 600.0, max_force: 30.0, damping: 40.0,
     angular_stiffness: 20.0, angular_damping: 2.0}
