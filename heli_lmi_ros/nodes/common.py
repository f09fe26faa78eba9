"""rclpy plumbing shared by the nodes: parameters from the spec table, topics and QoS from the topic table, main().

Every node lives in a vehicle namespace (default ``heli``; launch ``namespace=``,
``PushRosNamespace`` or ``--ros-args -r __ns:=/other`` override it, as rcl's node-namespace
remapping takes precedence over the constructor's) and names its topics relatively.
"""

from __future__ import annotations

import contextlib
import faulthandler
import signal
import sys
import traceback
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import CallbackGroup
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import Executor, ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription

from heli_lmi_ros.bag.messages import MsgFactory
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.settings import SPEC_BY_NAME, ParamSpec, check_consistency, defaults
from heli_lmi_ros.topics import DEFAULT_NAMESPACE, DIAGNOSTICS, TopicSpec

FACTORY = MsgFactory.rclpy()


def qos(spec: TopicSpec, depth: int | None = None) -> QoSProfile:
    """Return the QoS of a topic in the topic table (``depth`` overrides the history depth)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth if depth is None else depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local else DurabilityPolicy.VOLATILE,
    )


def descriptor(name: str, read_only: bool = False) -> ParameterDescriptor:
    """Describe parameter ``name``: :func:`spec_descriptor` of its spec."""
    return spec_descriptor(SPEC_BY_NAME[name], read_only)


def spec_descriptor(spec: ParamSpec, read_only: bool = False) -> ParameterDescriptor:
    """Describe a parameter of spec ``spec``: its description and, for scalars, its range."""
    d = ParameterDescriptor(description=spec.description, read_only=read_only)
    d.additional_constraints = spec.range_text()
    if isinstance(spec.default, float) and spec.low is not None and spec.high is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
    elif isinstance(spec.default, int) and not isinstance(spec.default, bool) and (spec.low, spec.high) != (None, None):
        # an open end is int64's, the range of an INTEGER parameter itself
        low = -(2**63) if spec.low is None else int(spec.low)
        high = 2**63 - 1 if spec.high is None else int(spec.high)
        d.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    return d


class HeliNode(Node):
    """A node whose parameters come from :data:`heli_lmi_ros.settings.SPECS`.

    Every value, at start-up (launch file, ``--ros-args -p``) or on a later set, goes through the
    spec's check and the cross-field rules; a refused value is reported with its reason and
    leaves the node unchanged.  ``read_only`` names are fixed after start-up.
    """

    def __init__(
        self, name: str, params: Sequence[str], read_only: Sequence[str] = (), namespace: str = DEFAULT_NAMESPACE
    ) -> None:
        super().__init__(name, namespace=namespace)
        self._diag_pub: Publisher | None = None
        self._param_names = tuple(params)
        self._values: dict[str, Any] = defaults()
        self._declared = False
        self.add_on_set_parameters_callback(self._on_set)
        for p in self._param_names:
            self.declare_parameter(p, SPEC_BY_NAME[p].default, descriptor(p, read_only=p in read_only))
        self._declared = True
        check_consistency(self._values, self._param_names)

    @property
    def params(self) -> dict[str, Any]:
        """Current values of every spec parameter (defaults for those this node does not declare)."""
        return dict(self._values)

    def _on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        candidate = dict(self._values)
        try:
            for p in parameters:
                if p.name in SPEC_BY_NAME:
                    # rclpy hands array parameters over as array.array, which ParamSpec.check accepts
                    candidate[p.name] = SPEC_BY_NAME[p.name].check(p.value)
            if self._declared:
                check_consistency(candidate, self._param_names)
        except ConfigError as exc:
            self.get_logger().error(f"parameter refused: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        changed = {k for k in candidate if candidate[k] != self._values[k]}
        self._values = candidate
        if self._declared and changed:
            self.on_parameters_changed(changed)
        return SetParametersResult(successful=True)

    def on_parameters_changed(self, names: set[str]) -> None:
        """Apply changed parameters ``names`` at run time (a hook; the base node does nothing)."""

    def now_ns(self) -> int:
        """Return the node clock's time in nanoseconds (simulated time under ``use_sim_time``)."""
        return self.get_clock().now().nanoseconds

    # -- topics of the table, relative to this node's namespace ----------------------------------
    # rclpy gives every publisher and subscription two QoS event handlers (incompatible QoS, incompatible type)
    # that only log a warning; each is a waitable the executor adds to, and checks in, a new wait set at every
    # spin, in Python: about 7 µs a handler per spin (benchmarks/bench_controller.py --spin-cost).  ``events``
    # False leaves them out where the warning cannot come or comes from the other side.
    def publisher(self, spec: TopicSpec, events: bool = True) -> Publisher:
        """Create a publisher on ``spec`` (relative name, so in this node's namespace) with the table's QoS.

        ``events`` False: without rclpy's default QoS event handlers (a ROS subscriber that requests an incompatible
        QoS, or another type, warns on its side).
        """
        callbacks = PublisherEventCallbacks(use_default_callbacks=events)
        return self.create_publisher(FACTORY.cls(spec.msgtype), spec.relative, qos(spec), event_callbacks=callbacks)

    def subscription(
        self,
        spec: TopicSpec,
        callback: Callable[[Any], None],
        group: CallbackGroup | None = None,
        raw: bool = False,
        events: bool = True,
    ) -> Subscription:
        """Subscription on ``spec`` in this node's namespace with the table's QoS (``raw``: the CDR bytes).

        ``events`` False: without rclpy's default QoS event handlers, for a best-effort volatile topic, which every
        publisher's QoS can serve (a publisher of another type shows as the missing input it is).
        """
        return self.create_subscription(
            FACTORY.cls(spec.msgtype),
            spec.relative,
            callback,
            qos(spec),
            callback_group=group,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=events),
            raw=raw,
        )

    def status_name(self, name: str) -> str:
        """Name a /diagnostics status with the vehicle: ``heli_lmi_ros: controller (/heli)``."""
        return f"{name} ({self.get_namespace()})"

    def publish_statuses(self, statuses: Sequence[tuple[int, str, str, dict[str, Any]]]) -> None:
        """Publish ``(level, name, message, values)`` tuples on the global /diagnostics, names tagged."""
        if self._diag_pub is None:
            self._diag_pub = self.publisher(DIAGNOSTICS, events=False)
        tagged = [(level, self.status_name(name), message, values) for level, name, message, values in statuses]
        self._diag_pub.publish(FACTORY.diagnostics(self.now_ns(), tagged))


def make_executor(kind: str) -> Executor:
    """Make the executor named by the ``executor`` parameter; ConfigError if this rclpy lacks it."""
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            raise ConfigError(
                "'executor' events needs rclpy.experimental.EventsExecutor, which this rclpy does not have; "
                "use single_threaded or multi_threaded"
            ) from None
        return EventsExecutor()
    return MultiThreadedExecutor() if kind == "multi_threaded" else SingleThreadedExecutor()


class Interrupts:
    """SIGINT for the life of :func:`main_for`: a KeyboardInterrupt the first time, remembered, later ones ignored.

    Installed before ``rclpy.init``, whose C handler (shutting the context down) chains to it.
    The KeyboardInterrupt lands wherever the main thread is; inside rclpy's message conversion
    (``take_message``) pybind11 turns it into a RuntimeError ("Unable to convert call argument"),
    so the exit code asks :meth:`shutting_down`, not the exception's type.  After the first
    interrupt, and once the clean-up has begun, a SIGINT raises nothing: the clean-up finishes.
    """

    def __init__(self) -> None:
        self.seen = False
        self.armed = True
        self._previous = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.armed and not self.seen:
            self.seen = True
            raise KeyboardInterrupt

    def shutting_down(self) -> bool:
        """Whether a SIGINT came or the context is down (SIGTERM, an external ``rclpy.shutdown``)."""
        return self.seen or not rclpy.ok()

    def restore(self) -> None:
        """Put the previous SIGINT handler back."""
        signal.signal(signal.SIGINT, self._previous)


def main_for(make_node: Callable[[], HeliNode], args: Sequence[str] | None = None) -> int:
    """Init, build the node, spin until shutdown; exit codes: 0 clean, 1 runtime failure, 2 bad parameter.

    The executor is the node's ``executor`` parameter (single-threaded where not declared).  An
    exception raised once the shutdown has begun (SIGINT, SIGTERM: :class:`Interrupts`) is part of
    the shutdown, whatever the executor was doing: exit code 0, the exception named on stderr.
    """
    # A crash in native code (rcl, DDS, a compressor) then leaves the Python stacks of every thread on stderr
    # (the launch log), not only launch's 'exit code -11'; a stderr without a file descriptor has none.
    with contextlib.suppress(OSError, ValueError, AttributeError):
        faulthandler.enable()
    interrupts = Interrupts()
    rclpy.init(args=args)
    node = None
    executor = None
    code = 0
    try:
        node = make_node()
        executor = make_executor(node.params["executor"])
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SystemExit as exc:
        code = int(exc.code or 0)
    except (ConfigError, InvalidParameterValueException, InvalidParameterTypeException) as exc:
        print(f"[heli_lmi_ros] bad parameter: {exc}", file=sys.stderr)
        code = 2
    except Exception as exc:  # noqa: BLE001 - report, then exit non-zero rather than hang
        if interrupts.shutting_down():
            print(f"[heli_lmi_ros] shutting down; {type(exc).__name__} ignored: {exc}", file=sys.stderr)
        else:
            traceback.print_exc()
            code = 1
    finally:
        interrupts.armed = False
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        interrupts.restore()
    return code
