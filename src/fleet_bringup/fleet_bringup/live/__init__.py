"""Watching a fleet live: the Foxglove WebSocket server of ``fleet run --foxglove`` and
``fleet bag play --foxglove`` (``foxglove_server``)."""

FOXGLOVE_PORT = 8765  # the SDK's and the Foxglove app's default
