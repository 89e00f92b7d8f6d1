# The operator grabs the tool and moves it 6 cm along y like a hand (a spring, up to 30 N),
# then lets go: the robot should follow (admittance) and hold the taught pose afterwards.
name: relocate
segments:
  - {kind: spring, start_s: 3.0, duration_s: 2.0, offset: [0.0, 0.06, 0.0], stiffness: 800.0, max_force: 30.0}
