"""Following the nodes a command started: their milestones on ``~/progress``, their subscriptions, their exit.

Every long-running node (babbler, explorer, learner, imitator) publishes its milestone lines (``trial 3/20``,
``pose 5/30, ETA 40 s``, ...) on ``<namespace>/<node name>/progress`` (std_msgs/String, latched:
:data:`bhr_driver.node_utils.PROGRESS_QOS`) as it logs them. :class:`ProgressRelay` passes the ones that match
its patterns on to the terminal, once each; :func:`wait_for_subscriptions` waits, by graph introspection, until a
node (the recorder) subscribes to its topics; :func:`wait_exit` waits for a node to finish by itself. A child's
stderr is read only to say why it failed. See docs/design.md, "The demo".
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol

from std_msgs.msg import String

from bhr_driver.node_utils import PROGRESS_QOS
from bhr_ws.graph import GraphError, NodeGraph, NodeProcess, Probe, exit_description, normalise_namespace, resolve_name

__all__ = ["ProgressRelay", "Say", "progress_topic", "say", "wait_exit", "wait_for_subscriptions"]

Say = Callable[[str], None]
#: Seconds to let a node's last milestones (published just before it exits) arrive after it exited.
FINAL_LINES_S = 0.5


def say(text: str) -> None:
    """Print one line of the command's own progress, time-stamped."""
    print(f"[bhr {time.strftime('%H:%M:%S')}] {text}", flush=True)


def progress_topic(node_name: str, namespace: str = "/") -> str:
    """The ``~/progress`` topic of the node named ``node_name`` in ``namespace`` (``/bhr2/babbler/progress``)."""
    return resolve_name(f"{node_name}/progress", namespace)


class _Messages(Protocol):
    messages: list[Any]


class ProgressRelay:
    """Passes a node's milestone lines on, once each: those matching one of ``patterns`` (all when none)."""

    def __init__(self, received: _Messages, patterns: Iterable[str], emit: Say, prefix: str = "") -> None:
        self.received, self.patterns, self.emit, self.prefix = received, [re.compile(p) for p in patterns], emit, prefix
        self._seen = 0

    @classmethod
    def follow(
        cls, probe: Probe, node_name: str, patterns: Iterable[str], emit: Say, prefix: str = "", namespace: str = "/"
    ) -> ProgressRelay:
        """Subscribe ``probe`` to ``~/progress`` of the node ``node_name`` in ``namespace``; start it before the
        node publishes much."""
        topic = progress_topic(node_name, namespace)
        return cls(probe.subscribe(topic, String, PROGRESS_QOS), patterns, emit, prefix)

    def new_lines(self) -> list[str]:
        """Every line received since the last call (unfiltered)."""
        messages = list(self.received.messages)
        new, self._seen = messages[self._seen :], len(messages)
        return [m.data for m in new]

    def poll(self) -> None:
        """Emit the new lines that match."""
        for line in self.new_lines():
            if not self.patterns or any(p.search(line) for p in self.patterns):
                self.emit(f"{self.prefix}{line}")


def failure(child: NodeProcess, what: str) -> GraphError:
    """``what`` happened to ``child``, with its last error line (why) and where its log is."""
    return GraphError(child.failure(what))


def wait_exit(graph: NodeGraph, proc: NodeProcess, timeout: float, relays: tuple[ProgressRelay, ...] = ()) -> int:
    """Wait for ``proc`` to finish by itself, relaying milestones, failing early if another child died."""
    deadline = time.monotonic() + timeout
    while proc.popen.poll() is None:
        for relay in relays:
            relay.poll()
        for child in graph.children:
            if child is not proc and child.returncode is None and not child.alive():
                raise failure(child, f"exited with {exit_description(child.popen.returncode)}")
        if time.monotonic() > deadline:
            raise failure(proc, f"did not finish within {timeout:.0f} s")
        time.sleep(0.2)
    if relays:
        time.sleep(FINAL_LINES_S)
    for relay in relays:
        relay.poll()
    proc.returncode = proc.popen.returncode
    if proc.returncode != 0:
        raise failure(proc, f"exited with {exit_description(proc.returncode)}")
    return proc.returncode


def wait_for_subscriptions(
    graph: NodeGraph, proc: NodeProcess, node_name: str, topics: Iterable[str], timeout: float, namespace: str = "/"
) -> None:
    """Wait until the node ``node_name`` in ``namespace`` (run by ``proc``) subscribes to every one of ``topics``.

    Relative topic names resolve in ``namespace``, as the node's own do. Seen through the graph (the probe's view
    of who subscribes to what); fails early if any child of ``graph`` died.
    """
    ns = normalise_namespace(namespace)
    wanted = [resolve_name(t, ns) for t in topics]
    node = graph.probe.node
    deadline = time.monotonic() + timeout

    def subscribed(topic: str) -> bool:
        return any(
            info.node_name == node_name and info.node_namespace == ns
            for info in node.get_subscriptions_info_by_topic(topic)
        )

    while not all(subscribed(t) for t in wanted):
        graph.check_alive()
        if not proc.alive() or time.monotonic() > deadline:
            missing = [t for t in wanted if not subscribed(t)]
            raise failure(proc, f"did not subscribe to {missing}")
        time.sleep(0.05)
