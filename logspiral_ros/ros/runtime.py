"""How every executable runs its nodes: arguments checked before anything opens, one
single-threaded executor, one-line errors, and a clean exit on the signals a terminal and
``ros2 launch`` send (Ctrl-C reaches the whole process group, launch forwards a second
SIGINT)."""
from __future__ import annotations

import argparse
import contextlib
import gc
import re
import signal
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence

import rclpy
from rclpy.context import Context
from rclpy.exceptions import NotInitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from logspiral_ros.hardware.realtime import SWITCH_INTERVAL_S
from logspiral_ros.ros.params import Param, ParamError, help_table
from logspiral_ros.tools.cli import OneLineParser


# rcl's parser says where its lexer stopped; a user needs the form that was expected
_RULE_FORMS = {'parameter override': "-p NAME:=VALUE, the value YAML (e.g. -p gain:=2.0)",
               'remap': '-r FROM:=TO (e.g. -r __ns:=/left)'}


def ros_args_error(err: Exception) -> str:
    """rcl's argument error without its source locations, on one line; a rule it could not
    parse with the form it expects instead of the lexer's detail."""
    text = str(err).split('arguments: ', 1)[-1]
    text = re.sub(r',? at /\S+:\d+', '', text).replace(' Error: error not set', '')
    text = ' '.join(text.split()).rstrip('.')
    rule = re.match(r"Couldn't parse (parameter override|remap) rule: '(.*)'\. Error: ", text)
    if rule:
        return f'cannot parse {rule.group(2)!r}: expected {_RULE_FORMS[rule.group(1)]}'
    return text


def split_args(prog: str, argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(our own flags, the full argument list for rclpy). A malformed ``--ros-args`` part
    is one line and exit code 2, before rclpy starts (rcl would log and raise)."""
    full = [prog, *argv]
    try:
        own = remove_ros_args(full)[1:]
    except _rclpy.RCLError as err:
        print(f'{prog}: error: --ros-args: {ros_args_error(err)}', file=sys.stderr)
        sys.exit(2)
    return own, full


def node_parser(prog: str, doc: str, tables: Sequence[Sequence[Param]]) -> OneLineParser:
    """A parser whose ``--help`` lists every parameter of the node (from its tables)."""
    params = '\n'.join(help_table(t) for t in tables)
    return OneLineParser(
        prog=prog, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter,
        usage=f'{prog} [-h] [--ros-args -p NAME:=VALUE ... --params-file FILE ...]',
        epilog=f'parameters (give with -p NAME:=VALUE or a --params-file):\n{params}')


def node_args(prog: str, doc: str, tables: Sequence[Sequence[Param]],
              argv: Sequence[str] | None) -> list[str]:
    """A single-node executable's command line: ``--help`` prints usage and the parameter
    table and exits 0, any other own flag is one line and exit 2; returns rclpy's args."""
    own, full = split_args(prog, sys.argv[1:] if argv is None else argv)
    node_parser(prog, doc, tables).parse_args(own)
    return full


_signalled = False     # a SIGINT came (quiet_repeat_signals' handler)


def _note_signal(signum: int, frame: object) -> None:
    # One store and nothing else: a handler that calls into a lock (threading.Event.set)
    # is re-entered by the next signal of a storm mid-call, down to a RecursionError.
    global _signalled
    _signalled = True


def quiet_repeat_signals() -> None:
    """Before rclpy.init: SIGINT only ends the context (rclpy's handler), never raises; one
    before rclpy's handler exists is remembered (:func:`init_unless_signalled`)."""
    # rclpy's own handler shuts the context down and then calls the Python-level handler
    # it replaced: the default one raises KeyboardInterrupt, which a second SIGINT (launch
    # forwards one after the terminal's) delivers in the middle of the clean-up. Ours only
    # takes note: rclpy's handler alone ends the executor.
    global _signalled
    _signalled = False
    signal.signal(signal.SIGINT, _note_signal)


def init_unless_signalled(args: list[str]) -> bool:
    """rclpy.init; False, the context shut down again, if a SIGINT came while rcl started
    (before rclpy installs its handler, which would have ended it): nothing is to run."""
    rclpy.init(args=args)
    if _signalled:
        rclpy.try_shutdown()
        ignore_late_signals()
        return False
    return True


def ignore_late_signals() -> None:
    """The very last step of an exit: a late second signal must not turn the exit code into
    "killed by SIGINT" while the interpreter finalises (CPython resets the signals Python
    handles to their default then)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def ends_on_signal(context: Context | None = None) -> Iterator[None]:
    """The block ended by a signal is a normal end: KeyboardInterrupt, the executor's
    ExternalShutdownException, and rclpy's errors (RCLError, NotInitializedException) once
    the signal shut ``context`` down; with it still up they are raised."""
    try:
        yield
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (_rclpy.RCLError, NotInitializedException):
        if rclpy.ok(context=context):           # not the context a signal ended: a fault
            raise


def spin_quietly(executor: SingleThreadedExecutor) -> None:
    """``executor.spin()`` for a thread of its own: returns when a signal (or the owner's
    shutdown) ends it, without a traceback in that thread."""
    with ends_on_signal(executor.context):
        executor.spin()


def build_frozen(create: Callable[[], Iterable[Node]], add: Callable[[Node], object]) -> None:
    """``add`` every node ``create`` yields, with the garbage collector paused, then move
    everything built so far into the collector's permanent generation (gc.freeze). A full
    collection over the startup heap (pinocchio models, path tables, rclpy) holds the GIL
    for a tenth of a second or more (README, benchmarks): the driver's CAN thread, running
    from the first node on, misses that many frames, and a gap with the rotor moving leaves
    the position uncertain. Frozen, later collections scan only what the loops allocate
    since."""
    gc.disable()
    try:
        for node in create():
            add(node)
    finally:
        gc.freeze()
        gc.enable()


def run_nodes(create: Callable[[], Iterable[Node]], name: str, args: list[str],
              on_exit: Callable[[Node], object] = lambda node: None,
              config_errors: tuple[type[Exception], ...] = ()) -> int:
    """An executable's main(): the nodes ``create`` yields, on one single-threaded executor
    (a multi-threaded one starves the 1 kHz loops: GIL). A bad parameter (ParamError or
    ``config_errors``) is one line on stderr and exit code 1. SIGINT/SIGTERM end it with
    0, also while the nodes are being built or a callback publishes; ``on_exit`` runs for
    every node built, last first."""
    quiet_repeat_signals()
    sys.setswitchinterval(SWITCH_INTERVAL_S)      # the driver's CAN thread: 1 kHz
    if not init_unless_signalled(args):
        return 0
    executor = SingleThreadedExecutor()   # before the nodes: a signal may end the context
    code = 0
    with _clean_up(executor) as clean_up:
        def add(node: Node) -> None:
            clean_up.callback(node.destroy_node)
            clean_up.callback(on_exit, node)
            executor.add_node(node)
        try:
            with ends_on_signal():
                build_frozen(create, add)
                executor.spin()
        except (ParamError, *config_errors) as err:
            print(f'{name}: {" ".join(str(err).split())}', file=sys.stderr)   # one line
            code = 1
    return code


def _clean_up(executor: SingleThreadedExecutor) -> contextlib.ExitStack:
    """The exit's steps; run_nodes adds each node's on_exit and destroy as it is built.
    They run in reverse: the node built last first, then the executor and the context.
    Every step runs even if one before it raised (bringup builds the driver first: a
    failing clean-up of another node must not keep it from zeroing the motor); their
    errors chain onto the one that ended the run, if any."""
    steps = contextlib.ExitStack()
    steps.callback(ignore_late_signals)
    steps.callback(rclpy.try_shutdown)
    steps.callback(executor.shutdown, timeout_sec=1.0)
    return steps
