"""A single-threaded executor for plain callbacks (functions, not coroutines; and the
tasks an action server creates), with less work per wake-up: :class:`PlainCallbackExecutor`.

rclpy's SingleThreadedExecutor wraps every callback in a Task and a coroutine and
triggers its guard condition twice per callback, so each message costs one more pass
through the wait set. This executor builds one wait set per wake-up over all of its
nodes' entities and runs every ready callback from it directly, with rclpy's own take
functions. Shutdown is rclpy's: SIGINT/SIGTERM trigger the signal guard condition and
shut the context down, which ends ``spin``.

rclpy's experimental EventsExecutor would be faster still, but on this project's hosts it
ignores SIGTERM and spins at full CPU. ``FLEET_EXECUTOR=rclpy`` selects rclpy's
SingleThreadedExecutor instead (the baseline of ``make bench``).
"""
from __future__ import annotations

import inspect
import os
import threading
from contextlib import ExitStack
from typing import Callable, Optional

from rclpy.exceptions import InvalidHandle
from rclpy.executors import Executor, ExternalShutdownException, ShutdownException, TimeoutException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription
from rclpy.utilities import timeout_sec_to_nsec

EXECUTORS = ('plain', 'rclpy')
BATCH_LIMIT = 500  # messages of one subscription run by one batch of BatchedSubscriptions


def make_executor(context=None) -> Executor:
    """The executor ``FLEET_EXECUTOR`` names: ``plain`` (default) or ``rclpy``."""
    choice = os.environ.get('FLEET_EXECUTOR', 'plain')
    if choice not in EXECUTORS:
        raise ValueError(f'FLEET_EXECUTOR: expected one of {list(EXECUTORS)}, got {choice!r}')
    if choice == 'rclpy':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    return PlainCallbackExecutor(context=context)


def take_and_run(subscription) -> bool:
    """Take one message of ``subscription`` and run its (plain) callback; False if none
    was waiting. rclpy's executors wrap each callback in a coroutine; this does not."""
    try:
        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
    except InvalidHandle:  # destroyed meanwhile
        return False
    if taken is None:
        return False
    if subscription._callback_type is Subscription.CallbackType.MessageOnly:
        result = subscription.callback(taken[0])
    else:
        result = subscription.callback(*taken)
    if inspect.iscoroutine(result):
        result.close()
        raise AsyncCallbackError('PlainCallbackExecutor runs plain callbacks only; use rclpy.executors.SingleThreadedExecutor '
                                 'for coroutine callbacks')
    return True


class BatchedSubscriptions:
    """Subscriptions read in batches: :class:`PlainCallbackExecutor` does not wake for them, and a
    timer of ``period`` wall seconds takes every queued message and runs its callback.
    For an observer that must see every message but not at once (the run's monitor): a
    wake-up costs more than taking and reading a message. Under another executor the
    subscriptions are also served one by one as usual; each message is taken once."""

    def __init__(self, node, period: float, after: Callable[[], None] | None = None) -> None:
        from rclpy.clock import Clock, ClockType
        self.subscriptions: list = []
        self.after = after  # run after each batch
        self.timer = node.create_timer(period, self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_timer(self) -> None:
        self.drain()
        if self.after is not None:
            self.after()

    def add(self, subscription):
        subscription.fleet_batched = True
        self.subscriptions.append(subscription)
        return subscription

    def drain(self) -> int:
        """Run the queued messages, at most ``BATCH_LIMIT`` per subscription (the rest
        in the next batch: a reader slower than its writers would never leave the loop,
        and the executor would serve nothing else); returns how many."""
        count = 0
        for subscription in self.subscriptions:
            for _ in range(BATCH_LIMIT):
                if not take_and_run(subscription):
                    break
                count += 1
        return count


class AsyncCallbackError(RuntimeError):
    """A callback awaited something: this executor runs plain callbacks only."""


def _run(coroutine_function: Optional[Callable]) -> None:
    if coroutine_function is None:
        return
    coroutine = coroutine_function()
    try:
        coroutine.send(None)
    except StopIteration:
        return
    coroutine.close()
    raise AsyncCallbackError('PlainCallbackExecutor runs plain callbacks only; use rclpy.executors.SingleThreadedExecutor '
                             'for coroutine callbacks')


class PlainCallbackExecutor(Executor):
    """Runs the callbacks of its nodes in the thread that calls :meth:`spin`.

    The entities and their handles are gathered once and kept until the nodes' entities
    change (rclpy wakes the executor on every create/destroy), not on every wake-up.
    """

    def __init__(self, *, context=None) -> None:
        super().__init__(context=context)
        self._entities_key: tuple = ()
        self._entities_stack: ExitStack | None = None
        self._entities: tuple = ()
        self._entities_dirty = True
        self._wait_set = None
        self._guard_pointer = self._guard.handle.pointer
        # held while the entities are in use (gathered, waited on); shutdown() from another
        # thread takes it before letting the handles go
        self._entities_lock = threading.Lock()

    def spin_once(self, timeout_sec: Optional[float] = None) -> None:
        """Wait for work and run it; raises ShutdownException once shut down, so a loop
        around it in another thread ends instead of spinning."""
        try:
            self._wait_and_run(timeout_sec)
        except TimeoutException:
            pass

    def spin(self) -> None:
        try:
            while self._context.ok() and not self._is_shutdown:
                self.spin_once()
        except ShutdownException:
            pass

    def spin_once_until_future_complete(self, future, timeout_sec: Optional[float] = None) -> None:
        self.spin_once(timeout_sec)

    def spin_until_future_complete(self, future, timeout_sec: Optional[float] = None) -> None:
        raise NotImplementedError('PlainCallbackExecutor runs plain callbacks only; futures need SingleThreadedExecutor')

    def shutdown(self, timeout_sec: Optional[float] = None) -> bool:
        done = super().shutdown(timeout_sec)  # wakes a thread blocked in wait()
        with self._entities_lock:
            self._release_entities()
        return done

    def _release_entities(self) -> None:
        if self._entities_stack is not None:
            self._entities_stack.close()  # lets destroyed entities go
        self._entities_stack, self._entities, self._entities_key = None, (), ()
        self._entities_dirty = True
        self._wait_set = None

    @staticmethod
    def _node_entities(node) -> tuple:
        """A node's entities by kind, in the order the groups below are kept."""
        return (node.subscriptions, node.timers, node.services, node.clients, node.guards, node.waitables)

    def _gather_entities(self) -> tuple:
        """The entities to wait on, gathered again only after the executor's guard
        condition fired (rclpy triggers it whenever a node gains or loses an entity)."""
        if not self._entities_dirty and self._entities_stack is not None:
            return self._entities
        self._entities_dirty = False
        nodes = self.get_nodes()
        key = tuple(id(entity) for node in nodes for group in self._node_entities(node) for entity in group)
        if key == self._entities_key and self._entities_stack is not None:
            return self._entities
        self._release_entities()
        stack = ExitStack()
        groups: list[list] = [[], [], [], [], [self._guard, self._sigint_gc], []]
        for guard in groups[4]:  # in use while waited on, like every other entity
            stack.enter_context(guard.handle)
        for node in nodes:
            for index, entities in enumerate(self._node_entities(node)):
                for entity in entities:
                    try:
                        stack.enter_context(entity if index == 5 else entity.handle)
                    except InvalidHandle:  # destroyed meanwhile
                        continue
                    groups[index].append(entity)
        subscriptions, timers, services, clients, guards, waitables = groups
        counts = [len(subscriptions), len(guards), len(timers), len(clients), len(services), 0]
        for waitable in waitables:
            extra = waitable.get_num_entities()
            for index, value in enumerate((extra.num_subscriptions, extra.num_guard_conditions, extra.num_timers,
                                           extra.num_clients, extra.num_services, extra.num_events)):
                counts[index] += value
        self._entities_stack, self._entities_key = stack, key
        with self._context.handle:  # reused: cleared and refilled on every wake-up
            self._wait_set = _rclpy.WaitSet(*counts, self._context.handle)
        # (handle, its pointer, entity) once, not through properties on every wake-up
        self._entities = tuple([(e.handle, e.handle.pointer, e) for e in group]
                               for group in (subscriptions, timers, services, clients, guards)) + (waitables,)
        return self._entities

    def _wait_and_run(self, timeout_sec: Optional[float]) -> None:
        with self._entities_lock:
            if self._is_shutdown:
                raise ShutdownException()
            entities = self._gather_entities()
            ready = self._wait(entities, timeout_sec)
        subscriptions, timers, services, clients, guards, waitables = entities
        ready_timers, ready_subscriptions, ready_services, ready_clients, ready_guards, ready_waitables = ready
        if self._guard_pointer in ready_guards:
            self._entities_dirty = True
        for handle, pointer, timer in timers:
            if pointer in ready_timers and handle.is_timer_ready():
                _run(self._take_timer(timer))
        for _, pointer, subscription in subscriptions:
            if pointer in ready_subscriptions:
                take_and_run(subscription)
        for _, pointer, service in services:
            if pointer in ready_services:
                _run(self._take_service(service))
        for _, pointer, client in clients:
            if pointer in ready_clients:
                _run(self._take_client(client))
        for _, pointer, guard in guards[2:]:
            if pointer in ready_guards and guard.callback is not None:
                _run(self._take_guard_condition(guard))
        for waitable in ready_waitables:
            _run(self._take_waitable(waitable))
        if self._tasks:
            self._run_tasks()

    def _run_tasks(self) -> None:
        """Tasks made by ``create_task`` (an action server's goal executions): each runs
        until it waits on a future again; a waiting one is tried at every wake-up."""
        with self._tasks_lock:
            tasks = [entry[0] for entry in self._tasks]
        for task in tasks:
            if not task.done():
                task()
        with self._tasks_lock:
            self._tasks = [entry for entry in self._tasks if not entry[0].done()]

    def _wait(self, entities: tuple, timeout_sec: Optional[float]) -> tuple:
        subscriptions, timers, services, clients, guards, waitables = entities
        if not self._context.ok():
            raise ExternalShutdownException()
        with self._context.handle:
            wait_set = self._wait_set
            wait_set.clear_entities()
            for handle, _, entity in subscriptions:
                if not getattr(entity, 'fleet_batched', False):
                    wait_set.add_subscription(handle)
            for handle, _, _ in guards:
                wait_set.add_guard_condition(handle)
            for handle, _, _ in timers:
                wait_set.add_timer(handle)
            for handle, _, _ in clients:
                wait_set.add_client(handle)
            for handle, _, _ in services:
                wait_set.add_service(handle)
            for waitable in waitables:
                waitable.add_to_wait_set(wait_set)
            wait_set.wait(timeout_sec_to_nsec(timeout_sec))
            if self._is_shutdown:
                raise ShutdownException()
            if not self._context.ok():
                raise ExternalShutdownException()
            return (set(wait_set.get_ready_entities('timer')), set(wait_set.get_ready_entities('subscription')),
                    set(wait_set.get_ready_entities('service')) if services else (),
                    set(wait_set.get_ready_entities('client')) if clients else (),
                    set(wait_set.get_ready_entities('guard_condition')),
                    [w for w in waitables if w.is_ready(wait_set)] if waitables else ())
