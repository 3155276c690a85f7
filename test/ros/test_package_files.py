import ast
import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]


def test_launch_file_compiles_and_names_the_console_scripts():
    src = (ROOT / 'launch' / 'pipeline.launch.py').read_text()
    compile(src, 'pipeline.launch.py', 'exec')
    names = {n.value for n in ast.walk(ast.parse(src)) if isinstance(n, ast.Constant)}
    setup = (ROOT / 'setup.py').read_text()
    for node in ('keypoint_ingestion', 'mirror_calibration', 'pose_fitting', 'mcap_recorder'):
        assert node in names and f"'{node} = mirror_pose_ros.ros." in setup
    for node in ('keypoint_detector', 'video_publisher'):
        assert f"'{node} = mirror_pose_ros.ros.{node}:main'" in setup


def test_params_file_matches_the_declared_parameters():
    params = yaml.safe_load((ROOT / 'config' / 'pipeline.yaml').read_text())
    fitting = params['pose_fitting']['ros__parameters']
    assert fitting['method'] == 'reflect' and fitting['mesh_every'] == 30
    for node, section in params.items():  # every node's keys are its declared parameters
        src = (ROOT / 'mirror_pose_ros' / 'ros' / f'{node}.py').read_text()
        for key in section['ros__parameters']:
            assert f"'{key}'" in src, (node, key)


def test_package_xml_is_format_3_with_the_message_dependencies():
    root = ET.parse(ROOT / 'package.xml').getroot()
    assert root.get('format') == '3' and root.find('name').text == 'mirror_pose_ros'
    deps = {e.text for e in root.findall('exec_depend')}
    assert {'rclpy', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'visualization_msgs',
            'diagnostic_msgs'} <= deps
    assert root.find('export/build_type').text == 'ament_python'


def test_the_tf2_msgs_built_at_install_is_the_ros_type():
    """tools/build_interfaces.sh built tf2_msgs into this environment: its TFMessage has
    the type hash of ros2/geometry2's (RIHS01_e369d0f0..., the one published type hash of
    Jazzy and Kilted), so a stock /tf subscriber (RViz, tf2) matches its publisher."""
    import json
    import sys

    from tf2_msgs.msg import TFMessage
    from geometry_msgs.msg import TransformStamped
    assert TFMessage(transforms=[TransformStamped()]).transforms[0].child_frame_id == ''
    desc = json.loads((Path(sys.prefix) / 'share' / 'tf2_msgs' / 'msg' /
                       'TFMessage.json').read_text())
    hashes = {h['type_name']: h['hash_string'] for h in desc['type_hashes']}
    assert hashes['tf2_msgs/msg/TFMessage'] == \
        'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087'
