"""The ``fleet`` command line: its verbs (``main``) and the ros2cli-like tools on a
live graph (``topic_tools``: topic verbs; ``graph_tools``: node, param and service verbs)."""
