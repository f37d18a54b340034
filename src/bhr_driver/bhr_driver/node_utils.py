"""Shared ROS edges for every BHR node: parameter descriptors and the clean run/shutdown pattern.

Every executable's ``main`` goes through :func:`run_node`, so all of them shut down the same way on
SIGINT and SIGTERM (no traceback, node destroyed before ``rclpy.try_shutdown``) and turn a bad start-up
(a parameter out of range, a port that cannot be opened) into one clear line on stderr and exit code 1.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable
from pathlib import Path

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node

__all__ = ["StartupError", "descriptor", "run_node"]


class StartupError(RuntimeError):
    """A node cannot start; the message names the parameter or resource and what was expected."""


def descriptor(
    description: str,
    *,
    float_range: tuple[float, float] | None = None,
    int_range: tuple[int, int] | None = None,
    read_only: bool = False,
) -> ParameterDescriptor:
    """A ParameterDescriptor with a description and, optionally, a validated numeric range."""
    result = ParameterDescriptor(description=description, read_only=read_only)
    if float_range is not None:
        result.floating_point_range = [FloatingPointRange(from_value=float_range[0], to_value=float_range[1])]
    if int_range is not None:
        result.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
    return result


def run_node(
    factory: Callable[[], Node],
    *,
    args: list[str] | None = None,
    threads: int = 1,
    cleanup: Callable[[Node], None] | None = None,
) -> None:
    """Create the node from ``factory`` and spin it until SIGINT/SIGTERM.

    Parameters
    ----------
    factory : callable
        Builds the node (after ``rclpy.init``); may raise :class:`StartupError`.
    args : list of str, optional
        Command-line arguments for ``rclpy.init``.
    threads : int
        1 for a single-threaded executor; more for a MultiThreadedExecutor, so that a node whose
        callbacks do I/O keeps answering parameters and services.
    cleanup : callable, optional
        Releases hardware before the node is destroyed (e.g. torque off, port closed).
    """
    prog = Path(sys.argv[0]).name
    # SIGTERM takes the same clean path as Ctrl-C. The signal is remembered: when it lands while rclpy is inside
    # a C++ call (taking a message), pybind11 turns the KeyboardInterrupt into a RuntimeError ("Unable to
    # convert call argument"), which after a signal is the interrupt, not a fault.
    signalled: list[int] = []

    def interrupt(signum: int, _frame: object) -> None:
        signalled.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    signal.signal(signal.SIGINT, interrupt)
    rclpy.init(args=args)
    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    node = None
    failed = False
    try:
        node = factory()
        executor.add_node(node)
        executor.spin()
    except (StartupError, ParameterException) as exc:
        print(f"{prog}: {exc}", file=sys.stderr, flush=True)
        failed = True
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        if not signalled:
            raise
    finally:
        executor.shutdown(timeout_sec=2.0)
        if node is not None:
            if cleanup is not None:
                cleanup(node)
            node.destroy_node()
        rclpy.try_shutdown()
    if failed:
        sys.exit(1)
