"""Configuration sections owned by the common layer: the bus and the system clock."""

from __future__ import annotations

from services.common.config import param, section


@section("bus")
class BusConfig:
    robot: str = param("panda", doc="robot name: keys live under a3cqp/<robot>/")
    mode: str = param("peer", choices=("peer", "client", "router"), doc="zenoh session mode")
    connect: list[str] = param([], doc="endpoints to connect to, e.g. tcp/127.0.0.1:7447")
    listen: list[str] = param([], doc="endpoints to listen on; empty = none (peer) or loopback")
    multicast_scouting: bool = param(False, doc="off: never send multicast on the LAN")
    router_endpoint: str = param("tcp/127.0.0.1:7447", doc="where `a3cqp router` listens")
    reject_log_period_s: float = param(1.0, 0.01, 60.0, doc="at most one log line per period")
    reconnect_period_s: float = param(1.0, 0.05, 60.0,
                                      doc="a peer retries its connect endpoints (the router) at least "
                                          "this often (Zenoh's default backs off to 4 s): after a router "
                                          "restart everyone is reachable through it again within this")
    client_connect_timeout_s: float = param(10.0, 0.0, 600.0,
                                            doc="a client (the secured profile's mode) waits this long "
                                                "for its router at start instead of failing at once: "
                                                "`a3cqp up` opens its own session while the router starts")


@section("clock")
class ClockConfig:
    mode: str = param("lockstep", choices=("lockstep", "realtime"),
                      doc="lockstep: sim advances on each torque command; realtime: wall clock")
    dt: float = param(0.001, 1e-4, 0.01, doc="simulation and QP period [s] (paper: 1 kHz)")
    agent_decimation: int = param(10, 1, 100, doc="sim steps per agent tick (paper: 100 Hz)")
    health_period_s: float = param(1.0, 0.1, 60.0, doc="health/<service> publication period")
    lockstep_timeout_s: float = param(1.0, 0.01, 60.0,
                                      doc="lockstep: a command missing this long is an error; the "
                                          "sim brakes (gravity compensation + damping) and steps on")
    hold_steps: int = param(5, 0, 100, doc="realtime: a late command's predecessor is held this many "
                                           "steps (5 ms), then the sim brakes")
    agent_stale_steps: int = param(50, 10, 10_000,
                                   doc="agent outputs older than this many steps (5 agent periods) are "
                                       "stale: the controller blends in the safe weights")
    scene_decimation: int = param(33, 1, 1000, doc="state/scene every N steps (~30 Hz)")
    truth_decimation: int = param(10, 1, 1000, doc="truth/<scene> every N steps (100 Hz)")


@section("robot")
class RobotConfig:
    """What the simulator and the controller must agree on: the arm, the sensor and the tool.

    The controller builds its Pinocchio model from the same URDF, reduced to the arm joints, with
    the tool's mass added to the flange and a tool-centre-point frame at ``tcp_offset`` from
    ``flange_link``; the simulator mounts the same tool on its F/T sensor.
    """

    kind: str = param("sim", choices=("sim", "franka"),
                      doc="sim: the PyBullet Panda over the bus (state/joints, cmd/torque); franka: a "
                          "Franka FR3 through libfranka, its 1 kHz loop inside the controller process "
                          "(the franka section; docs/robot.md)")
    urdf: str = param("franka_panda/panda.urdf", doc="relative to pybullet_data, or absolute")
    n_joints: int = param(7, 7, 7, doc="arm joints driven in torque control")
    flange_link: str = param("panda_link8", doc="link the F/T sensor is bolted to")
    q_ready: list[float] = param([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
                                 -3.0, 3.8, doc="Franka 'ready' pose: away from singularities")
    tau_max: list[float] = param([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0], 0.0, 100.0,
                                 doc="Panda joint torque limits [N m] (datasheet)")
    dq_max: list[float] = param([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61], 0.0, 5.0,
                                doc="Panda joint velocity limits [rad/s] (datasheet)")
    ddq_max: list[float] = param([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0], 0.0, 50.0,
                                 doc="Panda joint acceleration limits [rad/s^2] (datasheet)")
    armature: list[float] = param([], 0.0, 5.0, length=(0, 7),
                                  doc="rotor inertia added to the diagonal of the model's B [kg m^2]; "
                                      "empty = none (the PyBullet Panda simulates none; the FR3's: "
                                      "franka.armature)")
    tcp_speed_max: float = param(0.5, 0.05, 3.0,
                                 doc="bound on the tool-tip speed [m/s] that the system must respect "
                                     "whatever fails or pushes (tests/system/test_faults*, "
                                     "benchmarks/faults.py): 5x the jobs' 0.1 m/s; the controller holds "
                                     "it (controller.tcp_speed_share, limits.ToolSpeedLimit) even when an "
                                     "operator's push would drive the admittance faster (F / C_d); "
                                     "ISO 10218-1's reduced speed is 0.25 m/s")
    tool: str = param("peg", choices=("peg", "polisher"), doc="tool on the F/T sensor")
    sensor_length: float = param(0.0333, 0.0, 0.1, doc="F/T sensor thickness [m] (ATI mini45: 33.3 mm)")
    sensor_mass: float = param(0.0917, 0.0, 1.0, doc="F/T sensor mass [kg] (ATI mini45)")
    peg_diameter: float = param(0.020, 0.005, 0.05, doc="peg Ø [m] (paper: 20.0 mm)")
    peg_length: float = param(0.100, 0.02, 0.3, doc="peg length below the sensor [m]")
    peg_mass: float = param(0.25, 0.0, 2.0, doc="peg mass [kg] (steel Ø20 x 100 mm)")
    disc_diameter: float = param(0.080, 0.02, 0.2, doc="polishing disc Ø [m]")
    disc_length: float = param(0.060, 0.01, 0.2, doc="polisher length below the sensor [m]")
    disc_mass: float = param(0.40, 0.0, 2.0, doc="polisher mass [kg]")
