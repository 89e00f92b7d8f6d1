"""Configuration of the Viser dashboard (section ``dashboard`` of ``a3cqp.yaml``)."""

from __future__ import annotations

from services.common.config import param, section


@section("dashboard")
class DashboardConfig:
    render_hz: float = param(30.0, 1.0, 120.0,
                             doc="3D scene refresh rate: controller/status (100 Hz, the robot's joints "
                                 "included) is sampled at this rate")
    plot_hz: float = param(10.0, 0.5, 60.0,
                           doc="uPlot refresh rate: each refresh resends the whole window, so lower "
                               "than the 3D rate")
    window_s: float = param(20.0, 1.0, 300.0, doc="rolling plot window [s of sim time] (issue: ~20 s)")
    history: int = param(1200, 100, 20000, doc="samples kept per plot (>= window x sample rate)")
    force_scale: float = param(0.01, 1e-4, 1.0, doc="arrow length per newton [m/N]: 20 N -> 0.2 m")
    push_max: float = param(40.0, 1.0, 200.0, doc="largest force of the push sliders [N]")
    push_duration_s: float = param(0.5, 0.01, 10.0, doc="default duration of a slider push [s]")
    handle_stiffness: float = param(200.0, 1.0, 5000.0,
                                    doc="draggable handle: force = stiffness x displacement [N/m], "
                                        "clipped to push_max (a 10 cm drag = 20 N)")
    handle_hold_s: float = param(0.2, 0.02, 5.0,
                                 doc="duration of each handle wrench: re-sent while dragging, so the "
                                     "push ends by itself if the dashboard dies mid-drag")
    recordings_dir: str = param("runs/recordings", doc="where record start writes its MCAP files")
    login: str = param("auto", choices=("auto", "always"),
                       doc="auto: the controls need the access token whenever the page is served "
                           "beyond loopback (--host other than 127.0.0.1); always: on loopback too. "
                           "Without the token a client sees the bus read-only")
