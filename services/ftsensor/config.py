"""Parameters of the F/T sensor service (an ATI Net F/T read through pynetft, published on
``state/ft`` in place of the simulator's reading on a real robot).

The reading must arrive as the controller expects the simulator's (services/common/robot_description.py,
services/controller/model.py): the wrench on the tool, in N and N m, in the frame of the URDF
``tool`` link, whose origin is the sensor's tool-side face (``tool_joint``).  Mounting assumption:
the sensor's z axis is the flange axis and its x / y axes are those of the ``tool`` link; ATI's
sensing origin is moved to the tool-side face with the Net F/T's own tool transform (its web page),
so no transform is applied here.
"""

from __future__ import annotations

from services.common.config import param, section

FORCE_UNITS = ("N", "lbf", "klbf", "kN", "kgf")                          # pynetft.ForceUnit values
TORQUE_UNITS = ("N-m", "N-mm", "lbf-in", "lbf-ft", "kgf-cm", "kN-m")     # pynetft.TorqueUnit values


@section("ftsensor")
class FtSensorConfig:
    # --- where the sensor is -----------------------------------------------------------------
    sensor_host: str = param("127.0.0.1",
                             doc="the Net F/T's address; on a real cell its address on the sensor "
                                 "network (ATI's factory default is 192.168.1.1). The default is "
                                 "loopback so that nothing is sent to the LAN by accident")
    rdt_port: int = param(49152, 1, 65535, doc="UDP port of the RDT protocol (ATI: always 49152)")
    http_port: int = param(80, 1, 65535,
                           doc="HTTP port of the sensor's configuration page (/netftapi2.xml), "
                               "where pynetft discovers the calibration when no override is given")
    # --- calibration -------------------------------------------------------------------------
    calibration_override: bool = param(False,
                                       doc="false: pynetft reads counts per unit and the units from "
                                           "the sensor over HTTP (the sensor knows its calibration); "
                                           "true: the four fields below, for a sensor whose HTTP "
                                           "server is off or firewalled (and for the tests)")
    counts_per_force: float = param(1_000_000.0, 1e-3, 1e9,
                                    doc="counts per force unit (the sensor's cfgcpf); only with "
                                        "calibration_override")
    counts_per_torque: float = param(1_000_000.0, 1e-3, 1e9,
                                     doc="counts per torque unit (the sensor's cfgcpt); only with "
                                         "calibration_override")
    force_unit: str = param("N", choices=FORCE_UNITS,
                            doc="unit of counts_per_force (the sensor's scfgfu); converted to N")
    torque_unit: str = param("N-m", choices=TORQUE_UNITS,
                             doc="unit of counts_per_torque (the sensor's scfgtu; ATI often ships "
                                 "N-mm); converted to N m")
    # --- stream ------------------------------------------------------------------------------
    bias_at_start: bool = param(True,
                                doc="send the software-bias command once the stream runs: the tool's "
                                    "weight and the sensor's offset at the start pose read as zero. "
                                    "Start the service with the tool touching nothing; the bias holds "
                                    "for that orientation only (no gravity compensation here)")
    publish_rate_hz: float = param(1000.0, 0.0, 10_000.0,
                                   doc="at most this many readings per second on state/ft (pynetft's "
                                       "sample_rate_limit_hz): the controller's 1 kHz; the Net F/T "
                                       "streams up to 7 kHz. 0 = every record the sensor sends")
    queue_size: int = param(64, 1, 100_000,
                            doc="records buffered between pynetft's receive thread and the publisher: "
                                "64 ms at 1 kHz covers a GC pause; older records are dropped by pynetft "
                                "(counted) and any older than silence_timeout_s by this service")
    silence_timeout_s: float = param(0.05, 0.002, 10.0,
                                     doc="no record for this long: the sensor is silent, nothing is "
                                         "published and health says so. 50 ms is 50 control periods, "
                                         "far beyond network jitter, well within a human's reaction")
    receive_timeout_s: float = param(0.1, 0.005, 10.0,
                                     doc="pynetft's receive timeout: after this long without a record "
                                         "it restarts the stream (reconnect) or faults (fail_stop); "
                                         "above silence_timeout_s so that a short gap is only silence")
    reconnect_initial_delay_s: float = param(0.05, 0.001, 10.0,
                                             doc="first back-off before a restart of the stream "
                                                 "(pynetft's default is 0.25 s; a force loop wants "
                                                 "its sensor back sooner)")
    reconnect_max_delay_s: float = param(1.0, 0.001, 60.0,
                                         doc="longest back-off between restarts of a dead stream")
    recovery_policy: str = param("reconnect", choices=("reconnect", "fail_stop"),
                                 doc="reconnect: pynetft restarts the stream after a timeout, a "
                                     "serious device status or a malformed-packet storm; fail_stop: "
                                     "the first fault ends the service (exit 1) and the launcher's "
                                     "restart policy decides")
    # --- what is published -------------------------------------------------------------------
    frame: str = param("tool",
                       doc="FtWrench.frame: the URDF link whose frame the reading is in; the "
                           "controller reads state/ft in the `tool` link frame (origin at "
                           "tool_joint, the sensor's tool-side face), see the module docstring")
