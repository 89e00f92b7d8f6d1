# The one configuration file of a3cqp. Every value is validated on load (range, type);
# the justification of each parameter is in the `doc` of its field in the section's module:
#   bus, clock, robot -> services/common/settings.py
#   sim               -> services/sim/config.py
#   controller        -> services/controller/config.py
#   agents            -> services/agents/config.py
#   training          -> training/config.py
# A section or field left out takes its default.
bus:
  robot: panda
  mode: peer
  multicast_scouting: false

robot:
  tcp_speed_max: 0.5  # [m/s] the tool tip never goes faster, whatever service fails

clock:
  mode: lockstep
  dt: 0.001
  agent_decimation: 10

controller:
  kp: 900.0          # IK, eq. 10-11 (K_v = 2 sqrt(K_p))
  ktheta: 100.0
  kq: 25.0           # JC, eq. 23
  epsilon: 0.001     # JC weight relative to IK (eq. 1)
  posture_weight: 100.0  # nullspace posture, inertia metric (docs/controller.md, section 7)
  tikhonov_qdd: 1.0e-7
  cp: 100.0          # eq. 5
  cv: 20.0
  lambda_d_lin: 2.0  # AC, eq. 17-18
  lambda_d_rot: 0.2
  cd_lin: 40.0
  cd_rot: 10.0
  ac_form: consistent
  fd_max: [20.0, 20.0, 20.0, 5.0, 5.0, 5.0]
  f_max: [100.0, 100.0, 100.0, 25.0, 25.0, 25.0]  # a sanity bound: FC bounds the contact force
  mu: 0.5
  contact_force: 2.0
  safe_blend_tau: 0.5
  backend: compiled  # the step in C++; fused: the same in Python; python: the task classes (docs/controller.md)

agents:
  e_max: 0.10
  f_env_max: 20.0
  f_ope_max: 20.0
  fd_max: 20.0
  sigma_w: 6.0
  sigma_f: 10.0
  alpha: [2.5, 3.0, 2.0, 0.1]
  policy: training/policies/search_axis.npz
  train_policy: training/policies/a2c_from_search_axis.pt

training:
  mass: 3.6          # eq. 35's Lambda: the Panda's Cartesian mass at q_ready (gains: controller)

sim:
  table_height: 0.0
  physics:
    solver_iterations: 10
    contact_threshold: 0.0002
    contact_breaking_threshold: 0.001
    joint_damping: 0.05
    brake_damping: 10.0
  peg:
    hole_diameter: 0.0205
    hole_depth: 0.030
    mouth_height: 0.34
    position_error: 0.001   # the block clamped up to 1 mm from where the job believes it [m]
    tilt_deg: 3.66          # and tilted |N(3.66, 0.45)| deg, which the job does not know
    tilt_sd_deg: 0.45

recorder:
  compression: zstd
  chunk_size: 1048576   # bytes before compression; a chunk also closes every flush_period_s
  flush_period_s: 1.0   # SIGKILL / power loss loses at most this much
  queue_size: 1000000   # Zenoh callback -> writer thread; a full queue is a counted drop

dashboard:
  render_hz: 30.0       # 3D refresh; the 1 kHz streams are sampled at this rate
  plot_hz: 10.0         # uPlot refresh (each resends the window)
  window_s: 20.0        # rolling plot window [s of sim time]
  force_scale: 0.01     # arrow length per newton [m/N]
  push_max: 40.0        # push sliders / drag handle limit [N]
  login: auto           # controls need the access token when served beyond loopback

security:
  dir: runs/secure      # `a3cqp secure init` writes here (0700, never committed)
  auth: tls             # mutual TLS; `password`: user/password fallback (unencrypted)
  robots: [panda]       # one identity per process and robot
  router_hosts: [localhost, 127.0.0.1, "::1"]  # in the router's certificate
  cert_days: 365
