"""The executables' exit when a signal ends the context in the middle of the executor's
wait: rclpy then raises RCLError (the wait set cannot be built on a shut-down context), not
ExternalShutdownException; that must be exit code 0 with the clean-up done (the recorder
closes its bag: a fresh-clone CI run saw it exit 1 on SIGTERM), while the same error on a
live context is a real fault. The race is made deterministic: the executor's spin shuts
the context down and raises as rclpy does. And a clean-up that fails must not skip the
other nodes' (the driver's zero frames)."""
import os
import subprocess
import sys

import pytest
from logspiral_ros.tools.bag import needs_recovery
from ros_helpers import ROOT

pytestmark = pytest.mark.ros

# str.format templates: no braces in them but the fields
RACE = '''
import sys
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

def spin(self):
    if {shut_down}:
        rclpy.shutdown()          # what rclpy's SIGTERM handler does
    raise _rclpy.RCLError('failed to initialize wait set: the given context is not valid')

SingleThreadedExecutor.spin = spin
'''
NODELESS = RACE + '''
from logspiral_ros.ros import runtime
def create():
    yield from ()
sys.exit(runtime.run_nodes(create, 'probe', ['probe'], lambda node: None))
'''
RECORDER = RACE + '''
from logspiral_ros.nodes import recorder
sys.exit(recorder.main(['-o', {bag!r}, '--topics', '/probe/none']))
'''
# spinning ends with {error}; the second node's clean-up fails
FAILING_CLEAN_UP = '''
import signal
import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from logspiral_ros.ros import runtime

def spin(self):
    raise {error}

def create():
    yield Node('first')
    yield Node('second')

def on_exit(node):
    print('on_exit', node.get_name(), flush=True)
    if node.get_name() == 'second':
        raise RuntimeError('the second clean-up failed')

SingleThreadedExecutor.spin = spin
try:
    runtime.run_nodes(create, 'probe', ['probe'], on_exit)
finally:
    print('context valid after:', rclpy.ok(), flush=True)
    print('SIGINT ignored:', signal.getsignal(signal.SIGINT) is signal.SIG_IGN, flush=True)
'''

# Ctrl-C while the recorder is being built: its bag is open, run_nodes does not have it yet
RECORDER_BUILT = '''
import sys
from logspiral_ros.nodes import recorder

def scan(self):
    raise KeyboardInterrupt

recorder.BagRecorder._scan = scan
sys.exit(recorder.main(['-o', {bag!r}, '--topics', '/probe/none']))
'''

# Ctrl-C while rcl starts, before rclpy has its signal handler
EARLY_SIGNAL = '''
import os
import signal
import rclpy
from rclpy.node import Node
from logspiral_ros.ros import runtime

real_init = rclpy.init

def init(*args, **kwargs):
    os.kill(os.getpid(), signal.SIGINT)
    real_init(*args, **kwargs)

rclpy.init = init
built = []

def create():
    built.append(Node('probe'))
    yield built[-1]

code = runtime.run_nodes(create, 'probe', ['probe'])
print('built', len(built), 'code', code, flush=True)
'''


def _run(script: str, shut_down: bool, **fields) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-c', script.format(shut_down=shut_down, **fields)],
                          cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                          capture_output=True, text=True, timeout=60)


def test_a_signal_during_the_wait_is_a_clean_exit():
    proc = _run(NODELESS, shut_down=True)
    assert proc.returncode == 0 and 'Traceback' not in proc.stderr, proc.stderr


def test_the_same_error_on_a_live_context_is_a_fault():
    proc = _run(NODELESS, shut_down=False)
    assert proc.returncode == 1 and 'RCLError' in proc.stderr, proc.stderr


def test_the_recorder_closes_its_bag_and_exits_0(tmp_path):
    bag = tmp_path / 'run'
    proc = _run(RECORDER, shut_down=True, bag=str(bag))
    assert proc.returncode == 0, proc.stderr
    assert f'record: closed {bag}: 0 messages' in proc.stdout
    assert not needs_recovery(bag)                   # closed, not left "recording"


@pytest.mark.parametrize('error', ['KeyboardInterrupt', "_rclpy.RCLError('a real fault')"])
def test_a_failing_clean_up_does_not_skip_the_others(error):
    """bringup builds the driver first, so it is cleaned up last: another node's failing
    clean-up must not keep it from zeroing the motor, nor leave the context up; a fault
    that ended the run is still reported with it."""
    proc = _run(FAILING_CLEAN_UP, shut_down=False, error=error)
    assert proc.stdout.split('\n')[:4] == ['on_exit second', 'on_exit first',
                                            'context valid after: False',
                                            'SIGINT ignored: True'], proc.stdout
    assert proc.returncode == 1 and 'the second clean-up failed' in proc.stderr, proc.stderr
    assert ('a real fault' in proc.stderr) == ('RCLError' in error), proc.stderr


def test_a_signal_while_the_recorder_is_built_closes_its_bag(tmp_path):
    """Its bag is open before run_nodes holds the node (whose clean-up would close it)."""
    bag = tmp_path / 'run'
    proc = _run(RECORDER_BUILT, shut_down=False, bag=str(bag))
    assert proc.returncode == 0 and 'Traceback' not in proc.stderr, proc.stderr
    assert bag.exists() and not needs_recovery(bag)


def test_a_signal_while_rcl_starts_ends_the_run_before_any_node():
    """rclpy installs its handler after rcl_init, which can take a while: a Ctrl-C then
    must not be lost (the node would run on as if none came)."""
    proc = _run(EARLY_SIGNAL, shut_down=False)
    assert proc.returncode == 0 and 'Traceback' not in proc.stderr, proc.stderr
    assert proc.stdout.strip() == 'built 0 code 0', proc.stdout
