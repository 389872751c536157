"""The ``fleet`` CLI: scenarios, orchestration, offline simulation, recording, topic tools, reports."""
