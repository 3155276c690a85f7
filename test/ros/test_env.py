import os
import subprocess
import sys

from mirror_pose_ros.ros.env import apply_ros_safety, per_run_domain_id


def test_apply_ros_safety_forces_localhost_and_fills_defaults():
    env = apply_ros_safety({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
                            'ROS_STATIC_PEERS': '10.0.0.1'})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_STATIC_PEERS' not in env
    assert 1 <= int(env['ROS_DOMAIN_ID']) <= 100
    assert os.path.isdir(env['ROS_LOG_DIR'])


def test_existing_domain_and_log_dir_are_kept(tmp_path):
    env = apply_ros_safety({'ROS_DOMAIN_ID': '42', 'ROS_LOG_DIR': str(tmp_path)})
    assert env['ROS_DOMAIN_ID'] == '42' and env['ROS_LOG_DIR'] == str(tmp_path)


def test_per_run_domain_id_is_not_default_domain():
    assert per_run_domain_id(0) == 1 and per_run_domain_id(99) == 100
    assert per_run_domain_id(100) == 1


def test_wrapper_runs_command_with_safe_environment():
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET')
    out = subprocess.run([sys.executable, '-m', 'mirror_pose_ros.ros.env', '--', sys.executable,
                          '-c', 'import os; print(os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"])'],
                         env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == 'LOCALHOST'


def test_rclpy_talks_over_loopback():
    """The Kilted wheels work here: a message goes from a publisher to a subscriber."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('env_probe', context=context)
        got = []
        node.create_subscription(String, 'probe', lambda m: got.append(m.data), 10)
        pub = node.create_publisher(String, 'probe', 10)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        for i in range(50):
            pub.publish(String(data=f'hello {i}'))
            executor.spin_once(timeout_sec=0.05)
            if got:
                break
        assert got and got[0].startswith('hello')
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_freeze_startup_heap_moves_live_objects_out_of_collection():
    import gc

    from mirror_pose_ros.ros.common import freeze_startup_heap
    alive = [[i] for i in range(1000)]  # tracked containers
    try:
        freeze_startup_heap()
        assert gc.get_freeze_count() >= 1000
        collectable = {id(o) for o in gc.get_objects()}  # the frozen ones are not listed
        assert not any(id(x) in collectable for x in alive)
        fresh = [0]
        assert id(fresh) in {id(o) for o in gc.get_objects()}
    finally:
        gc.unfreeze()
