# Seeded random pushes up to 10 N, a new one every 0.25 s, for 2 s.
name: perturb
segments:
  - {kind: random, start_s: 2.0, duration_s: 2.0, max_force: 10.0, period_s: 0.25, seed: 1}
