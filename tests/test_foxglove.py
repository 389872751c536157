"""`fleet run --foxglove`: a client of its own (the `websockets` package, the Foxglove
WebSocket protocol as the Foxglove app speaks it) subscribes, decodes with the MCAP ROS 2
decoder, sets parameters and publishes a goal; and the pure helpers."""
import asyncio
import json
import signal
import struct

import numpy as np
import pytest
import websockets

from fleet_bringup.record.run_record import RunRecord
from helpers import BIN, OutputReader, metrics

SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']
MESSAGE_DATA, TIME, CLIENT_MESSAGE_DATA = 0x01, 0x02, 0x01  # binary opcodes, server and client


class Client:
    """The protocol's client side, written here: JSON control messages, binary data."""

    def __init__(self, socket) -> None:
        self.socket, self.channels, self.status, self.parameters = socket, {}, [], []
        self.messages: dict[int, list[tuple[int, bytes]]] = {}
        self.times: list[int] = []  # the server's time (lockstep: the fleet's /clock)

    async def send(self, **message) -> None:
        await self.socket.send(json.dumps(message))

    async def receive(self, until, timeout: float = 60.0) -> None:
        """Read messages until ``until()`` holds."""
        async with asyncio.timeout(timeout):
            while not until():
                message = await self.socket.recv()
                if isinstance(message, bytes) and message[0] == TIME:
                    self.times.append(struct.unpack_from('<Q', message, 1)[0])
                    continue
                if isinstance(message, bytes):
                    assert message[0] == MESSAGE_DATA, message[0]
                    subscription, log_time = struct.unpack_from('<IQ', message, 1)
                    self.messages.setdefault(subscription, []).append((log_time, message[13:]))
                    continue
                found = json.loads(message)
                if found['op'] == 'advertise':
                    self.channels.update({c['topic']: c for c in found['channels']})
                elif found['op'] == 'status':
                    self.status.append(found['message'])
                elif found['op'] == 'parameterValues':
                    self.parameters.append({p['name']: p.get('value') for p in found['parameters']})


def decoder(channel: dict):
    from mcap_ros2._dynamic import generate_dynamic
    assert channel['encoding'] == 'cdr' and channel['schemaEncoding'] == 'ros2msg'
    return generate_dynamic(channel['schemaName'], channel['schema'])[channel['schemaName']]


async def exercise(url: str) -> dict:
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS) as socket:
        assert socket.subprotocol in SUBPROTOCOLS
        client = Client(socket)
        await client.receive(lambda: {'/fleet/markers', '/uav1/odom', '/clock'} <= set(client.channels))
        odom, markers = client.channels['/uav1/odom'], client.channels['/fleet/markers']
        await client.send(op='subscribe', subscriptions=[{'id': 1, 'channelId': odom['id']},
                                                         {'id': 2, 'channelId': markers['id']}])
        await client.receive(lambda: len(client.messages.get(1, [])) >= 20 and client.messages.get(2))
        odometry = [decoder(odom)(payload) for _, payload in client.messages[1][-20:]]
        marker_array = decoder(markers)(client.messages[2][-1][1])
        # a live parameter set, and a refused one
        await client.send(op='setParameters', id='k_z', parameters=[{'name': '/uav1/controller.fsmc.k_z', 'value': 3}])
        await client.receive(lambda: any(p.get('/uav1/controller.fsmc.k_z') == 3.0 for p in client.parameters))
        await client.send(op='setParameters', id='bad', parameters=[{'name': '/uav1/controller.fsmc.k_z', 'value': -1}])
        await client.receive(lambda: any('refused' in s for s in client.status))
        await client.send(op='getParameters', id='read', parameterNames=['/uav1/controller.fsmc.k_z'])
        await client.receive(lambda: len(client.parameters) >= 3)
        # a goal on /goal_pose, as the app's publish panel sends it
        await client.send(op='advertise', channels=[{'id': 7, 'topic': '/goal_pose', 'encoding': 'json',
                                                     'schemaName': 'geometry_msgs/msg/PoseStamped'}])
        goal = {'header': {'frame_id': 'world'}, 'pose': {'position': {'x': 0.5, 'y': 0.5, 'z': 3.0},
                                                          'orientation': {'w': 1.0}}}
        await socket.send(struct.pack('<BI', CLIENT_MESSAGE_DATA, 7) + json.dumps(goal).encode())
        await client.receive(lambda: len(client.messages.get(1, [])) >= 200)  # the fleet flies on meanwhile
        return {'channels': {t: c['schemaName'] for t, c in client.channels.items()}, 'odometry': odometry,
                'markers': marker_array, 'parameters': client.parameters,
                'status': client.status, 'times': client.times,
                'log_times': [t for t, _ in client.messages[1]], 'stamps': [
                    (m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec) for m in
                    (decoder(odom)(payload) for _, payload in client.messages[1])]}


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_a_foxglove_client_watches_sets_a_parameter_and_sends_a_goal(mode, tmp_path, ros_env, processes):
    out = tmp_path / 'run'
    run = OutputReader(processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--mode', mode, '--duration',
                                        '3000', '--out', str(out), '--quiet', '--no-figures', '--foxglove', '0',
                                        '--domain-id', ros_env['ROS_DOMAIN_ID']], ros_env))
    run.wait_until_flying()
    line = run.output[run.output.index('fleet: foxglove: ws://127.0.0.1:'):].splitlines()[0]
    seen = asyncio.run(exercise(line.split()[2]))
    run.process.send_signal(signal.SIGINT)
    code, output = run.finish()
    assert code == 130, output
    # the bag's topics and types: the shipped layout (config/foxglove_layout.json) sees what it sees on a bag
    from fleet_bringup.record.bag_recorder import scenario_topics
    from fleet_bringup.scenario import load_scenario
    assert seen['channels'] == scenario_topics(load_scenario('paper_formation'))
    assert seen['parameters'][-1] == {'/uav1/controller.fsmc.k_z': 3.0}  # the refused -1 changed nothing
    assert any("fsmc.k_z = -1 refused" in s for s in seen['status']), seen['status']
    # what the client decoded is what the run recorded
    state = RunRecord.load(out / 'trajectory.npz').vehicles['uav1'].state
    for message in seen['odometry']:
        p = message.pose.pose.position
        assert np.any(np.all(state[:, :3] == [p.x, p.y, p.z], axis=1)), (p.x, p.y, p.z)
    assert seen['markers'].markers and all(m.header.frame_id == 'world' for m in seen['markers'].markers)
    if mode == 'lockstep':  # the server's time is sim time, each message logged at its stamp
        assert seen['times'] and seen['times'] == sorted(seen['times'])
        assert seen['stamps'] == seen['log_times']
    found = metrics(out)
    assert [(c['node'], c['name'], c['new']) for c in found['parameter_changes']] == [
        ('/uav1/controller', 'fsmc.k_z', 3.0)]
    assert [c['request']['position'] for c in found['commands'] if c['source'] == 'goal_pose'] == [[0.5, 0.5, 3.0]]


async def watch_bag(url: str, topic: str, count: int) -> list[tuple[int, bytes]]:
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS) as socket:
        client = Client(socket)
        await client.receive(lambda: topic in client.channels)
        await client.send(op='subscribe', subscriptions=[{'id': 1, 'channelId': client.channels[topic]['id']}])
        await client.receive(lambda: len(client.messages.get(1, [])) >= count)
        return client.messages[1]


def test_a_bag_played_to_foxglove_sends_each_message_as_the_bag_holds_it(recorded, ros_env, processes):
    from rosbags.rosbag2 import Reader
    bag = recorded / 'bag'
    with Reader(bag) as reader:
        held = [(t, bytes(raw)) for c, t, raw in reader.messages() if c.topic == '/uav1/odom']
    process = processes.start([str(BIN / 'fleet'), 'bag', 'play', str(bag), '--foxglove', '0', '--rate', '4'], ros_env)
    player = OutputReader(process)
    player.wait_for('foxglove: ws://127.0.0.1:', 120.0)
    line = player.output[player.output.index('foxglove: ws://'):].splitlines()[0]
    try:
        got = asyncio.run(watch_bag(line.split()[1].rstrip(';'), '/uav1/odom', len(held)))
    except (websockets.exceptions.ConnectionClosed, TimeoutError) as error:
        raise AssertionError(f'{error!r}; the player said:\n{player.output}') from error
    assert got == held  # every message, its bytes and its bag time
    code, output = player.finish(timeout=120)
    assert code == 0 and 'played' in output, output


def test_parameter_names_and_stamps():
    from fleet_bringup.live.foxglove_server import cdr_stamp_ns, split_parameter_name, starts_with_stamp
    from fleet_common.message_types import fleet_typestore
    assert split_parameter_name('/uav1/controller.fsmc.k_z') == ('/uav1/controller', 'fsmc.k_z')
    with pytest.raises(ValueError, match="parameter 'k_z': expected <node>.<name>"):
        split_parameter_name('k_z')
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    message = Odometry()
    message.header.stamp.sec, message.header.stamp.nanosec = 12, 340
    assert starts_with_stamp(fleet_typestore(), 'nav_msgs/msg/Odometry')
    assert not starts_with_stamp(fleet_typestore(), 'visualization_msgs/msg/MarkerArray')
    assert cdr_stamp_ns(serialize_message(message)) == 12_000_000_340


def test_the_bag_server_sends_its_time_once_per_step_of_it():
    from fleet_bringup.live.foxglove_server import TimeBroadcast
    times = TimeBroadcast(step_ns=10)
    assert [t for t in (0, 2, 4, 9, 10, 11, 25, 26, 35, 36) if times.due(t)] == [0, 10, 25, 35]
    assert times.due(0)  # played again (--loop): from the start
