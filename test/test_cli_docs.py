"""docs/cli.md against the parsers: every command has its row, every flag of a command is
in its row and nothing else is, and every option's --help shows its default."""

import re
from pathlib import Path

import pytest

from mirror_pose_ros.cli import build_parser
from mirror_pose_ros.ros.live import build_parser as live_parser
from mirror_pose_ros.ros.pipeline import build_parser as pipeline_parser

DOC = Path(__file__).resolve().parents[1] / 'docs' / 'cli.md'
FLAG = re.compile(r'--[A-Za-z0-9][A-Za-z0-9-]*')


def _rows():
    """{command: its row's first cell} of docs/cli.md's command table."""
    rows = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r'\| `([a-z-]+)[^`]*` \|', line)
        if m:
            rows[m.group(1)] = line.split(' | ')[0]
    return rows


def _commands():
    sub = next(a for a in build_parser()._actions if a.choices and a.dest == 'command')
    out = dict(sub.choices)
    out['pipeline'] = pipeline_parser('mirror-pose pipeline')  # (their own parsers)
    out['live'] = live_parser('mirror-pose live')
    return out


def _flags(parser):
    return {o for a in parser._actions for o in a.option_strings
            if o.startswith('--') and o != '--help'}


def test_every_command_has_a_row_and_nothing_else_does():
    assert set(_rows()) == set(_commands())


@pytest.mark.parametrize('name', sorted(_commands()))
def test_a_commands_row_lists_exactly_its_flags(name):
    rows = _rows()
    documented = set(FLAG.findall(rows[name]))
    if "detect's flags" in rows[name]:
        documented |= set(FLAG.findall(rows['detect']))
    flags = _flags(_commands()[name])
    assert documented == flags, (f'not in docs/cli.md: {sorted(flags - documented)}; '
                                 f'not a flag: {sorted(documented - flags)}')


@pytest.mark.parametrize('name', sorted(_commands()))
def test_every_option_has_help_and_shows_its_default(name):
    parser = _commands()[name]
    for action in parser._actions:
        if not action.option_strings or action.option_strings[0] in ('-h', '--help'):
            continue
        assert action.help, f'{name} {action.option_strings[-1]}: no help'
        if action.default is None or action.default is False:
            continue
        text = parser._get_formatter()._get_help_string(action) % {
            'default': action.default, 'prog': parser.prog}
        assert 'default' in text, f'{name} {action.option_strings[-1]}: no default shown'


def test_the_readme_detect_line_is_what_detect_prints():
    """The README's sample `detect` line has the shape format_summary prints today (the
    numbers aside)."""
    from mirror_pose_ros.detect.run import format_summary
    readme = ' '.join((DOC.parents[1] / 'README.md').read_text().split())
    sample = re.search(r'them\): `clip6\.mp4: (.*?); wrote det/annots`', readme).group(1)
    line = format_summary({'frames': 20, 'frames_2plus': 20, 'frames_paired': 20, 'fps': 19.9,
                           'paired_by': {'geometry': 20, 'tracks': 0, 'few joints': 0},
                           'people_per_frame': {'2': 20}})
    shape = re.sub(r'[0-9]+(\\\.[0-9]+)?', r'[0-9]+(\\.[0-9]+)?', re.escape(line))
    assert re.fullmatch(shape, sample), (sample, line)
