"""``main()`` of every node process: init, one executor, spin, a clean shutdown."""
from __future__ import annotations

import os

from .dds_profile import use_fleet_dds_profile
from .process_setup import FAST_EXIT_VARIABLE, end_without_teardown
from .publishers import drop_qos_event_handlers, log_published_counts


def run_node(factory, args=None) -> None:
    """``main()`` body shared by the nodes: init, spin, clean shutdown on SIGINT/SIGTERM."""
    run_nodes([factory], args)


def run_nodes(factories, args=None, link=None) -> None:
    """Nodes built by ``factories`` share one executor (``executor.make_executor``);
    ``link(nodes)``, if given, connects them once all are made.

    Publish counts are logged on the way out.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from .executor import make_executor

    use_fleet_dds_profile()
    rclpy.init(args=args)
    nodes = []
    executor = make_executor()
    try:
        for factory in factories:
            nodes.append(factory())
            drop_qos_event_handlers(nodes[-1])
            executor.add_node(nodes[-1])
        if link is not None:
            link(nodes)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        if rclpy.ok():
            raise
        # shutting down: rclpy may fail to take a message from a subscription that is
        # being torn down ("Unable to convert call argument"); that is not an error
    finally:
        log_published_counts()
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    if os.environ.get(FAST_EXIT_VARIABLE) == '1':
        end_without_teardown()
