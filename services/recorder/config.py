"""Configuration of the MCAP recorder and replayer (section ``recorder`` of ``a3cqp.yaml``)."""

from __future__ import annotations

from services.common.config import param, section


@section("recorder")
class RecorderConfig:
    chunk_size: int = param(1 << 20, 4096, 1 << 28,
                            doc="MCAP chunk size before compression [bytes]; a chunk also closes "
                                "every flush_period_s, whichever comes first")
    compression: str = param("zstd", choices=("zstd", "lz4", "none"), doc="chunk compression")
    flush_period_s: float = param(1.0, 0.05, 1.0,
                                  doc="at most this long between chunk flushes: a SIGKILL or a power "
                                      "loss loses at most this much of the recording (issue: 1 s)")
    split_period_s: float = param(300.0, 0.0, 86400.0,
                                  doc="start a new file (NAME.1.mcap, NAME.2.mcap, ...) this often; 0: "
                                      "one file.  MCAP keeps each chunk's index in memory until its "
                                      "file is closed (~1.3 kB a chunk, two a second at full-stack "
                                      "rate: ~9 MB an hour); 5 min bounds that to < 1 MB and makes "
                                      "files of ~120 MB, which a viewer opens at once")
    queue_size: int = param(1_000_000, 1000, 100_000_000,
                            doc="samples buffered between the Zenoh callback and the writer thread "
                                "(~200 s of the full stack); a sample arriving on a full queue is "
                                "a counted drop")
    drain_quiet_s: float = param(0.2, 0.01, 5.0,
                                 doc="a clean stop keeps receiving until nothing has arrived for this "
                                     "long, so that the samples in flight reach the file")
    drain_max_s: float = param(1.0, 0.0, 30.0,
                               doc="... but at most this long (a stack still running never goes quiet)")
    stats_period_s: float = param(10.0, 0.5, 3600.0, doc="per-channel stats printed this often")
    replay_start_delay_s: float = param(2.0, 0.0, 30.0,
                                        doc="replay: wait at most this long for every publisher to "
                                            "match a subscriber (a put before the route exists is lost)")
    replay_linger_s: float = param(0.5, 0.0, 10.0,
                                   doc="replay: keep the session open this long after the last put: "
                                       "closing it at once drops what is still in Zenoh's queues")
