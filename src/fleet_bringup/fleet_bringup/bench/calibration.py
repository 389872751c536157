"""Host calibration for ``make bench``: what this machine does, measured without the
fleet's own code, so that the fleet's figures can be set against the host they ran on.

* :func:`python_loop_rate`: iterations per second of a fixed pure-Python arithmetic loop
  (the interpreter's speed, what most of a node's tick is spent in);
* :func:`exchange`: a bare two-process rclpy exchange of the fleet's message types, one
  vehicle's lockstep tick: process ``ping`` sends a nav_msgs/Odometry, process ``pong``
  answers each with a geometry_msgs/WrenchStamped of the same stamp, reliable, each
  process spinning rclpy's SingleThreadedExecutor; the round trips per second and the CPU
  seconds both processes spend per round trip: one vehicle tick done the plain rclpy way.

``python -m fleet_bringup.bench.calibration ping|pong --count N`` is one side of the exchange
(each prints its JSON line); :func:`exchange` starts both.
"""
from __future__ import annotations

from fleet_common.process_setup import prepare_process

prepare_process()  # first: one OpenBLAS thread and the CPU affinity, before any thread starts

import argparse
import json
import os
import subprocess
import sys
import time

LOOP_ITERATIONS = 2_000_000
WARM_UP = 100  # round trips before the timed ones: discovery done, caches warm
PING_TOPIC, PONG_TOPIC = '/calibration/odom', '/calibration/cmd_wrench'


def python_loop_rate(iterations: int = LOOP_ITERATIONS) -> float:
    """Iterations per second of a fixed loop of float arithmetic in pure Python."""
    started = time.perf_counter()
    x = 0.0
    for i in range(iterations):
        x = (x + i * 0.5) * 0.999
    elapsed = time.perf_counter() - started
    assert x > 0.0
    return iterations / elapsed


def exchange(count: int, env: dict[str, str], timeout: float = 120.0) -> dict:
    """``count`` timed round trips between two processes on ``env``'s ROS domain."""
    command = [sys.executable, '-m', 'fleet_bringup.bench.calibration']
    pong = subprocess.Popen([*command, 'pong', '--count', str(count)], env=env, stdout=subprocess.PIPE, text=True)
    try:
        ping = subprocess.run([*command, 'ping', '--count', str(count)], env=env, stdout=subprocess.PIPE, text=True,
                              timeout=timeout, check=True)
        pong_out, _ = pong.communicate(timeout=30)
    finally:
        if pong.poll() is None:
            pong.kill()
            pong.wait()
    sent, answered = json.loads(ping.stdout.splitlines()[-1]), json.loads(pong_out.splitlines()[-1])
    return {'round_trips': count, 'round_trips_per_s': count / sent['wall_s'],
            'cpu_s_per_round_trip': (sent['cpu_s'] + answered['cpu_s']) / count}


def _side(role: str, count: int) -> None:
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
    rclpy.init()
    node = rclpy.create_node(f'calibration_{role}')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    total = WARM_UP + count
    state = {'seen': 0, 'timed_from': None}
    try:
        if role == 'pong':
            publisher = node.create_publisher(WrenchStamped, PONG_TOPIC, qos)

            def answer(msg: Odometry) -> None:
                reply = WrenchStamped()
                reply.header.stamp = msg.header.stamp
                reply.wrench.force.z = msg.pose.pose.position.z
                publisher.publish(reply)
                state['seen'] = max(state['seen'], msg.header.stamp.nanosec + 1)  # a resent ping counts once
                if state['seen'] == WARM_UP and state['timed_from'] is None:
                    state['timed_from'] = time.process_time()
            node.create_subscription(Odometry, PING_TOPIC, answer, qos)
            while state['seen'] < total:
                executor.spin_once(timeout_sec=1.0)
        else:
            publisher = node.create_publisher(Odometry, PING_TOPIC, qos)
            node.create_subscription(WrenchStamped, PONG_TOPIC, lambda msg: state.update(
                seen=max(state['seen'], msg.header.stamp.nanosec + 1)), qos)
            while publisher.get_subscription_count() == 0 or node.count_publishers(PONG_TOPIC) == 0:
                executor.spin_once(timeout_sec=0.05)
            time.sleep(0.5)  # both directions matched
            msg = Odometry()
            for k in range(total):
                if k == WARM_UP:
                    state['timed_from'], wall_from = time.process_time(), time.perf_counter()
                msg.header.stamp.nanosec = k
                msg.pose.pose.position.z = float(k)
                publisher.publish(msg)
                sent = time.monotonic()
                while state['seen'] <= k:
                    executor.spin_once(timeout_sec=1.0)
                    if state['seen'] <= k and k < WARM_UP and time.monotonic() - sent > 1.0:
                        # the pong's writer may match this reader after its first replies:
                        # those are lost (volatile), so an unanswered warm-up ping is sent again
                        publisher.publish(msg)
                        sent = time.monotonic()
            state['wall_s'] = time.perf_counter() - wall_from
        cpu = time.process_time() - state['timed_from']
        print(json.dumps({'role': role, 'cpu_s': cpu, 'wall_s': state.get('wall_s')}), flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('role', choices=('ping', 'pong'))
    parser.add_argument('--count', type=int, default=2000, help='timed round trips (after the warm-up)')
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error(f'--count: must be >= 1, got {args.count}')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    _side(args.role, args.count)
    return 0


if __name__ == '__main__':
    sys.exit(main())
