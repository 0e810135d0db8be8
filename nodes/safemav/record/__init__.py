"""MCAP recording, replay and flight reports (issue 12).

Cores (no rclpy): :mod:`.schema` (ros2msg schema text with nested definitions, header stamps from
raw CDR, QoS metadata), :mod:`.bag` (chunked compressed MCAP writer with splitting; ``recover``),
:mod:`.timing` (replay timing), :mod:`.series` (``load_series``: a recording as numpy arrays),
:mod:`.report` (figures + metrics).  Adapters: :mod:`.node` (``RecorderNode``), :mod:`.replay`
(``replay()`` in-process or ``safemav replay``).  Tools: ``safemav record`` (node.main),
``safemav replay`` (replay.main), ``safemav report`` (report.main), ``safemav mcap recover|info``
(cli.main), ``safemav bench record`` (bench.bench).
"""
