"""Ground: what reads and checks logs after a run (never flown).

The telemetry log's reader (``logs``), the raw CAN-log readers and player (``can_logs``), the
replay's pieces and its diff (``replay``, ``diff``). It imports neither sim nor tools
(tests/test_architecture.py).
"""
