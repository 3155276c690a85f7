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
    With ``--help`` on the node's command line (:func:`spin_node`), prints the parameters
    with their defaults and exits 0 instead.
    """
    if _HELP['node'] is not None:
        print(help_text(_HELP['node'], node.get_name(), specs, live))
        raise SystemExit(0)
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


_HELP = {'node': None}  # the node class whose --help was asked for (spin_node)
PEER_WAIT_S = 5.0  # a node alone on its domain this long says so, once


def help_text(node_class, name, specs, live=None):
    """``NODE --help``: what it does, how to set parameters, each with its default."""
    import os
    doc = (node_class.__doc__ or '').strip().split('\n')[0]
    lines = [f'{name}: {doc}', '',
             f'usage: {name} [--ros-args -p NAME:=VALUE ...]', '',
             'parameters (default):']
    for key, (default, text, _) in specs.items():
        ro = '' if live is None or key in live else ' (read-only once started)'
        lines.append(f'  {key} ({_shown(default)}): {text}{ro}')
    lines += ['', 'Nodes started in separate shells meet on ROS_DOMAIN_ID (now '
              f'{os.environ.get("ROS_DOMAIN_ID") or "unset: 0"}); discovery stays on this '
              'machine (MIRROR_POSE_DISCOVERY_RANGE=SUBNET to reach others).']
    return '\n'.join(lines)


def _shown(value):
    return repr(value) if isinstance(value, str) else str(value).lower() \
        if isinstance(value, bool) else str(value)


def _command_line(node_class, args):
    """The node's own arguments (before --ros-args): --help asks for the help text; a
    ``name:=value`` there is a ROS argument given without --ros-args (one-line error)."""
    import sys
    argv = list(sys.argv[1:] if args is None else args)
    own = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    if '-h' in own or '--help' in own:
        _HELP['node'] = node_class
    stray = [a for a in own if ':=' in a]
    if stray:
        print(f'{node_class.__module__.rsplit(".", 1)[-1]}: error: {stray[0]} is a ROS '
              f'parameter: pass it as '
              f'--ros-args -p {stray[0]}', file=sys.stderr)
        raise SystemExit(2)


def _say_if_alone(node):
    """Once, PEER_WAIT_S after start: a node that sees no other node on its domain says
    so (nodes in separate shells on different ROS_DOMAIN_IDs never meet)."""
    import os
    state = {}

    def check():
        state['timer'].cancel()
        others = [n for n in node.get_node_names() if n != node.get_name()]
        if not others:
            node.get_logger().warning(
                f'no other ROS 2 node seen in {PEER_WAIT_S:.0f} s on domain '
                f'{os.environ.get("ROS_DOMAIN_ID") or "0 (ROS_DOMAIN_ID unset)"}, discovery '
                f'{os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "?")}: start the other '
                'nodes with the same ROS_DOMAIN_ID')
    state['timer'] = node.create_timer(PEER_WAIT_S, check)


def spin_node(node_class, args=None, **kwargs):
    """Entry-point body: init, spin until Ctrl-C / SIGTERM, clean shutdown. ``--help``
    prints the node's parameters and exits 0."""
    import signal

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from mirror_pose_ros.ros.env import apply_node_defaults

    _command_line(node_class, args)
    apply_node_defaults()  # (one shell a node: all meet on ROS_DOMAIN_ID, or ROS's 0)
    # Ctrl-C as Python's KeyboardInterrupt, the context kept until the node has closed (with
    # rclpy's handler the context was gone first: 'Failed to publish log message to rosout')
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None

    def on_term(signum, frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)  # (also where a shell started it with SIGINT ignored)
    try:
        try:
            node = node_class(**kwargs)
        except (ValueError, RuntimeError, OSError) as exc:
            # A bad parameter, model file or video: one line, exit code 2 (no traceback).
            import sys
            print(f'{node_class.__module__.rsplit(".", 1)[-1]}: error: {exc}', file=sys.stderr)
            raise SystemExit(2) from None
        freeze_startup_heap()
        _say_if_alone(node)
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while node.context.ok():  # (woken every 0.2 s at least: Ctrl-C is Python's, above)
            executor.spin_once(timeout_sec=0.2)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
