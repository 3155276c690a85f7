"""Shared bits of the nodes: parameters with descriptors and validation, diagnostics, QoS."""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)
STREAM = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
# Fitted outputs: as STREAM, and the last 50 kept for subscribers that match late (a
# recorder started with the pipeline loses none of the first outputs to discovery).
# Volatile subscribers (rviz, the probes) match it too and get only new messages.
KEPT = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                  durability=DurabilityPolicy.TRANSIENT_LOCAL)


def offered_qos(node, topic, default):
    """The QoS to subscribe to ``topic`` with, adapted to its publishers as rosbag2 does:
    transient-local only where every publisher keeps history (a transient-local subscription
    does not match a volatile publisher), best-effort where any publisher is best-effort (a
    reliable one does not match it); ``default`` (its depth, and all of it when the topic has
    no publisher yet)."""
    infos = node.get_publishers_info_by_topic(topic)
    if not infos:
        return default
    offered = [i.qos_profile for i in infos]
    durable = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    return QoSProfile(
        depth=max([default.depth] + [q.depth for q in offered if durable]),
        durability=DurabilityPolicy.TRANSIENT_LOCAL if durable else DurabilityPolicy.VOLATILE,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)


def declare(node, specs, live=None, on_change=None):
    """Declare parameters: specs = {name: (default, description, validator or None)}.

    Validators return an error string or None; bad values are refused at start-up
    (ValueError) and on ``ros2 param set``. Parameters named in ``live`` apply when set:
    the returned dict is updated and ``on_change(name, value)`` called; every other one is
    read-only once the node runs (a set is refused, rather than accepted and ignored).
    Without ``live`` (None) every parameter may be set, as before, and the dict updated.
    """
    validators = {}
    for name, (default, text, check) in specs.items():
        read_only = live is not None and name not in live
        node.declare_parameter(name, default, ParameterDescriptor(
            description=text + (' (read-only once started)' if read_only else ''),
            read_only=read_only))
        if check is not None:
            validators[name] = check
    for name, check in validators.items():
        error = check(node.get_parameter(name).value)
        if error:
            raise ValueError(f'parameter {name}: {error}')

    values = {name: node.get_parameter(name).value for name in specs}

    def on_set(params):
        for p in params:
            if p.name in validators:
                error = validators[p.name](p.value)
                if error:
                    return SetParametersResult(successful=False, reason=f'{p.name}: {error}')
        return SetParametersResult(successful=True)

    def after_set(params):
        for p in params:
            if p.name in values:
                values[p.name] = p.value
                if on_change is not None:
                    on_change(p.name, p.value)
    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(after_set)
    return values


def positive(value):
    """Validator: > 0."""
    return None if value > 0 else 'must be > 0'


def non_negative(value):
    """Validator: >= 0."""
    return None if value >= 0 else 'must be >= 0'


def one_of(*choices):
    """Validator: one of ``choices``."""
    def check(value):
        return None if value in choices else f'must be one of {choices}'
    return check


def diagnostic(node, stamp, level, message, values):
    """A DiagnosticArray with one status named after the node."""
    status = DiagnosticStatus(level=level, name=node.get_name(), message=message,
                              hardware_id='mirror_pose_ros',
                              values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = stamp
    return msg


def repair_values(repairs):
    """Diagnostic values of a node's input repairs (validation.Repairs): one
    ``repaired <kind>`` count per kind seen so far (none while nothing was repaired)."""
    return {f'repaired {kind}': n for kind, n in sorted(repairs.counts.items())}


def warn_repairs(node, repairs, before):
    """Log once per kind, when it is first repaired: what and the first example."""
    for kind in repairs.counts:
        if kind not in before:
            node.get_logger().warning(f'input repaired: {kind} {repairs.KINDS[kind]} (first: '
                                      f'{repairs.examples[kind]}); counted in diagnostics')
            before.add(kind)


OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def freeze_startup_heap():
    """Move every object alive now (modules, torch, the body model: ~180k objects) out of
    the garbage collector's reach; call once the nodes are built.

    A full collection scans them all, ~35 ms on this machine, and one falls due every few
    hundred frames of message churn: a 35 ms stall in the fitting thread that showed up
    as the latency tail. Objects made later are collected as usual.
    """
    import gc
    gc.collect()
    gc.freeze()


def spin_node(node_class, args=None, **kwargs):
    """Entry-point body: init, spin until Ctrl-C / SIGTERM, clean shutdown."""
    import signal

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from mirror_pose_ros.ros.env import apply_ros_safety

    apply_ros_safety()
    rclpy.init(args=args)
    node = None

    def on_term(signum, frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, on_term)
    try:
        try:
            node = node_class(**kwargs)
        except (ValueError, RuntimeError, OSError) as exc:
            # A bad parameter, model file or video: one line, exit code 2 (no traceback).
            import sys
            print(f'{node_class.__name__}: error: {exc}', file=sys.stderr)
            raise SystemExit(2) from None
        freeze_startup_heap()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
