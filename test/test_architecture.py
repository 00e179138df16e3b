"""The package's rooms and what each may import (read from the source with ``ast``): a pure
core without rclpy (model, control, hardware, sim), no upward imports, and no node that
imports another node (shared ROS code lives in ``ros/``)."""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'logspiral_ros'

# room -> the rooms of ours it may import (besides itself); None: no rule but the node one
ALLOWED = {
    'model': set(),
    'control': {'model'},
    'hardware': {'model'},
    'sim': {'model', 'control', 'hardware'},
    'tools': {'model', 'control', 'hardware', 'sim', 'executables'},
    'ros': {'model', 'control', 'hardware', 'sim', 'tools'},
    'nodes': None,
}
PURE = ('model', 'control', 'hardware', 'sim')


def imports(path: Path) -> set[str]:
    """Every module ``path`` imports, at any depth (lazy imports in functions count)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f'{path.name}: a relative import (the rules read absolute ones)'
            # ``from logspiral_ros import sim`` and ``from logspiral_ros.nodes import driver``
            found.update(f'{node.module}.{alias.name}' for alias in node.names)
    return found


def modules(room: str) -> list[Path]:
    return sorted((PACKAGE / room).glob('*.py'))


@pytest.mark.parametrize('room', sorted(ALLOWED))
def test_rooms_import_only_what_is_below_them(room):
    allowed = ALLOWED[room]
    wrong = []
    for path in modules(room):
        for name in imports(path):
            parts = name.split('.')
            if parts[0] == 'rclpy' and room in PURE:
                wrong.append(f'{path.name}: {name} (the core has no rclpy)')
            if parts[0] != 'logspiral_ros' or len(parts) < 2 or parts[1] == room:
                continue
            if allowed is not None and parts[1] not in allowed:
                wrong.append(f'{path.name}: {name}')
    assert modules(room) and not wrong, wrong


def test_no_node_imports_another_node():
    wrong = [f'{path.name}: {name}' for path in modules('nodes') for name in imports(path)
             if name.startswith('logspiral_ros.nodes.')]   # ``from ... import`` adds the name
    assert not wrong, wrong


def test_the_rule_sees_a_sideways_import(tmp_path):
    """The checker itself: a lazy import inside a function is found."""
    module = tmp_path / 'x.py'
    module.write_text('def f():\n    from logspiral_ros.nodes.driver import PARAMS\n'
                      'from logspiral_ros.nodes import player\nfrom logspiral_ros import sim\n')
    found = imports(module)
    assert {'logspiral_ros.nodes.driver.PARAMS', 'logspiral_ros.nodes.player',
            'logspiral_ros.sim'} <= found
