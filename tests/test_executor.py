"""PlainCallbackExecutor: runs callbacks, timers and services like rclpy's, and shuts down cleanly."""
import os
import signal
import threading
import time

import pytest
import rclpy
from rcl_interfaces.srv import GetParameters
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Int32

from fleet_common.executor import BatchedSubscriptions, PlainCallbackExecutor
from helpers import BIN, pid_alive, wait_until


@pytest.fixture
def context(rclpy_context):
    return rclpy_context


def test_callbacks_timers_and_parameter_services_run(context):
    received, ticks = [], []
    node = rclpy.create_node('plain_a', context=context)
    other = rclpy.create_node('plain_b', context=context)
    node.declare_parameter('gain', 2.5)
    other.create_subscription(Int32, 'numbers', lambda m: received.append(m.data), 10)
    node.create_timer(0.01, lambda: ticks.append(1))
    publisher = node.create_publisher(Int32, 'numbers', 10)
    executor = PlainCallbackExecutor(context=context)
    executor.add_node(node)
    executor.add_node(other)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    # a client on rclpy's own executor talks to the plain one's parameter service
    client_node = rclpy.create_node('plain_client', context=context)
    client = client_node.create_client(GetParameters, '/plain_a/get_parameters')
    client_executor = SingleThreadedExecutor(context=context)
    client_executor.add_node(client_node)
    try:
        assert wait_until(lambda: publisher.get_subscription_count() > 0)
        for value in range(5):
            publisher.publish(Int32(data=value))
        assert client.wait_for_service(timeout_sec=10)
        future = client.call_async(GetParameters.Request(names=['gain']))
        client_executor.spin_until_future_complete(future, timeout_sec=10)
        assert future.result().values[0].double_value == 2.5
        assert wait_until(lambda: len(received) >= 5 and len(ticks) >= 4)
        assert received == [0, 1, 2, 3, 4]
        assert len(ticks) > 3
    finally:
        executor.shutdown(timeout_sec=1.0)  # from another thread, while it waits
        spinner.join(timeout=5)
        client_executor.shutdown()
    assert not spinner.is_alive()
    for n in (node, other, client_node):
        n.destroy_node()


def test_shutdown_from_another_thread_ends_a_spin_once_loop(context):
    node = rclpy.create_node('plain_loop', context=context)
    executor = PlainCallbackExecutor(context=context)
    executor.add_node(node)
    calls = []

    def loop():
        try:
            while context.ok():
                executor.spin_once(timeout_sec=0.1)
                calls.append(1)
        except Exception as error:  # ShutdownException ends the loop
            calls.append(type(error).__name__)

    spinner = threading.Thread(target=loop, daemon=True)
    spinner.start()
    time.sleep(0.5)
    executor.shutdown(timeout_sec=1.0)
    spinner.join(timeout=5)
    assert not spinner.is_alive()
    assert calls[-1] == 'ShutdownException'
    assert len(calls) < 200  # it waited (0.1 s timeouts: about 5 calls), it did not spin (thousands)
    node.destroy_node()


def cpu_seconds(pid: int) -> float:
    with open(f'/proc/{pid}/stat') as handle:
        fields = handle.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_node_process_idles_and_stops_on_a_signal(sig, ros_env, processes):
    """rclpy's EventsExecutor ignores SIGTERM and spins at full CPU on these hosts: this one does neither."""
    process = processes.start([str(BIN / 'dynamics_node'), '--ros-args', '-p', 'wait_for_start:=true'], ros_env)
    deadline = time.monotonic() + 60
    lines = []
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        lines.append(line)
        if 'dynamics up' in line or not line:
            break
    assert 'dynamics up' in lines[-1], ''.join(lines)
    before = cpu_seconds(process.pid)
    time.sleep(3.0)
    # waiting for /fleet/start costs next to nothing; a spinning executor takes whole seconds
    assert cpu_seconds(process.pid) - before < 0.6
    process.send_signal(sig)
    # it ends by itself, cleanly; how soon depends on the host's load, so no bound here
    rest, _ = process.communicate(timeout=30)
    assert process.returncode == 0, rest  # a native crash prints its Python stacks (faulthandler)
    assert not pid_alive(process.pid)


def test_fleet_executor_chooses_the_executor(monkeypatch, context):
    from fleet_common.executor import make_executor
    monkeypatch.setenv('FLEET_EXECUTOR', 'rclpy')
    assert isinstance(make_executor(context), SingleThreadedExecutor)
    monkeypatch.setenv('FLEET_EXECUTOR', 'fast')
    with pytest.raises(ValueError, match="FLEET_EXECUTOR: expected one of \\['plain', 'rclpy'\\], got 'fast'"):
        make_executor(context)
    monkeypatch.delenv('FLEET_EXECUTOR')
    assert isinstance(make_executor(context), PlainCallbackExecutor)


@pytest.mark.parametrize('executor_class', [PlainCallbackExecutor, SingleThreadedExecutor])
def test_batched_subscriptions_see_every_message_once_and_in_order(executor_class, context):
    """The PlainCallbackExecutor serves them only from the batch timer; rclpy's executor may also
    serve them one by one: either way each message arrives once, in order."""
    received, from_batch, batches = [], [], []
    observer = rclpy.create_node('batched_observer', context=context)
    batch = BatchedSubscriptions(observer, 0.05, after=lambda: batches.append(len(received)))
    draining = [False]
    drain = batch.drain

    def watched_drain():
        draining[0] = True
        try:
            return drain()
        finally:
            draining[0] = False

    batch.drain = watched_drain

    def on_message(msg):
        received.append(msg.data)
        from_batch.append(draining[0])

    batch.add(observer.create_subscription(Int32, 'burst', on_message, 200))
    sender = rclpy.create_node('burst_sender', context=context)
    publisher = sender.create_publisher(Int32, 'burst', 200)
    executor = executor_class(context=context)
    executor.add_node(observer)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        assert wait_until(lambda: publisher.get_subscription_count() > 0)
        for value in range(100):
            publisher.publish(Int32(data=value))
            if value % 10 == 0:
                time.sleep(0.01)
        wait_until(lambda: len(received) >= 100)
        time.sleep(0.2)
        assert received == list(range(100))
        assert batches, 'the batch timer never ran'
        if executor_class is PlainCallbackExecutor:
            assert all(from_batch), 'the PlainCallbackExecutor woke for a batched subscription'
    finally:
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5)
        observer.destroy_node()
        sender.destroy_node()


def test_a_batch_slower_than_its_writer_does_not_starve_the_executor(context, monkeypatch):
    """Messages coming faster than the batch runs them (4 kHz, 1 ms each): each batch runs at
    most BATCH_LIMIT of a subscription, so the executor's other callbacks still run; without
    the limit the batch would never end."""
    import fleet_common.executor as executor_module
    monkeypatch.setattr(executor_module, 'BATCH_LIMIT', 5)
    observer = rclpy.create_node('slow_observer', context=context)
    batch = BatchedSubscriptions(observer, 0.002)
    batch.add(observer.create_subscription(Int32, 'flood', lambda msg: time.sleep(0.001), 1000))
    ticks = []
    observer.create_timer(0.05, lambda: ticks.append(time.monotonic()))
    sender = rclpy.create_node('flood_sender', context=context)
    publisher = sender.create_publisher(Int32, 'flood', 1000)
    executor = PlainCallbackExecutor(context=context)
    executor.add_node(observer)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    sending = threading.Event()

    def flood():
        while not sending.is_set():
            for value in range(20):
                publisher.publish(Int32(data=value))
            time.sleep(0.005)

    flooder = threading.Thread(target=flood, daemon=True)
    try:
        assert wait_until(lambda: publisher.get_subscription_count() > 0)
        flooder.start()
        time.sleep(0.3)  # the queue fills
        spinner.start()
        # without the limit the first batch never ends and no tick comes
        assert wait_until(lambda: len(ticks) >= 10, timeout=60), ticks
    finally:
        sending.set()
        flooder.join(timeout=5)
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5)
        observer.destroy_node()
        sender.destroy_node()
