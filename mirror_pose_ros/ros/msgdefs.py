"""Full message definitions (with dependencies) for MCAP ros2msg schemas, read from the
installed ``share/<pkg>/msg/*.msg`` files, in rosbag2's concatenated layout."""

import os
import sys
from pathlib import Path

PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
              'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
SEPARATOR = '=' * 80


def _share_dirs():
    prefixes = [sys.prefix] + os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
    return [Path(p) / 'share' for p in prefixes if p]


def _msg_file(pkg, name):
    for share in _share_dirs():
        path = share / pkg / 'msg' / f'{name}.msg'
        if path.is_file():
            return path
    raise FileNotFoundError(f'no definition for {pkg}/msg/{name} under {_share_dirs()}')


def _dependencies(pkg, text):
    deps = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line or '=' in line.split()[0]:
            continue
        parts = line.split()
        if len(parts) < 2:
            continue
        base = parts[0].split('[')[0].split('<=')[0]
        if base in PRIMITIVES or (len(parts) > 2 and parts[2].startswith('=')):
            continue
        if '=' in line and base in PRIMITIVES:
            continue
        if '/' in base:
            dpkg, dname = base.split('/')[0], base.split('/')[-1]
        elif base == 'Header':
            dpkg, dname = 'std_msgs', 'Header'
        else:
            dpkg, dname = pkg, base
        deps.append((dpkg, dname))
    return deps


def message_definition(type_name):
    """'pkg/msg/Name' -> the definition text with every dependency appended."""
    pkg, _, name = type_name.split('/')
    main = _msg_file(pkg, name).read_text()
    out, seen, queue = [main.rstrip('\n')], set(), _dependencies(pkg, main)
    while queue:
        dpkg, dname = queue.pop(0)
        if (dpkg, dname) in seen:
            continue
        seen.add((dpkg, dname))
        text = _msg_file(dpkg, dname).read_text()
        out.append(f'{SEPARATOR}\nMSG: {dpkg}/{dname}\n{text.rstrip(chr(10))}')
        queue += _dependencies(dpkg, text)
    return '\n'.join(out) + '\n'


def import_message(type_name):
    """The Python class of 'pkg/msg/Name'."""
    import importlib
    pkg, sub, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{sub}'), name)
