"""config/gm6020.dbc against our codec (hardware/gm6020.py), both ways, with cantools as
the independent decoder/encoder; and the bring-up command line `candump | cantools decode`."""
import subprocess
import sys
from pathlib import Path

import cantools
import pytest
from hypothesis import given, settings, strategies as st

from logspiral_ros.hardware import gm6020
from logspiral_ros.hardware.gm6020 import Feedback, Mode

ROOT = Path(__file__).resolve().parents[1]
DBC = cantools.database.load_file(ROOT / 'config' / 'gm6020.dbc')
AMPS_PER_COUNT = 3.0 / 16384        # the protocol's scale, not the codec's helper

pytestmark = pytest.mark.unit
feedbacks = st.builds(Feedback, st.integers(1, 7), st.integers(0, 8191),
                      st.integers(-32768, 32767), st.integers(-32768, 32767),
                      st.integers(0, 255))


def command_values(limit):
    return st.dictionaries(st.integers(1, 7), st.integers(-limit, limit), min_size=1)


@given(feedbacks)
def test_our_feedback_frames_decode_with_cantools(fb):
    can_id, data = gm6020.encode_feedback(fb)
    message = DBC.get_message_by_frame_id(can_id)
    assert message.name == f'GM6020_Feedback_{fb.motor_id}' and message.length == len(data)
    assert DBC.decode_message(can_id, data) == {
        'Angle': fb.angle, 'Speed': fb.rpm, 'Current': fb.current * AMPS_PER_COUNT,
        'Temperature': fb.temperature}


@given(command_values(16384), command_values(30000))
def test_our_command_frames_decode_with_cantools(currents, voltages):
    for mode, raw, signal, scale in ((Mode.CURRENT, currents, 'Current', AMPS_PER_COUNT),
                                     (Mode.VOLTAGE, voltages, 'Voltage', 1)):
        decoded = {}
        for can_id, data in gm6020.encode_commands(mode, raw):
            decoded.update(DBC.decode_message(can_id, data))
        expected = {f'{signal}_{m}': raw.get(m, 0) * scale for m in range(1, 8)
                    if f'{signal}_{m}' in decoded}
        assert {k: v for k, v in decoded.items() if not k.startswith('Unused')} == expected
        assert all(v == 0 for k, v in decoded.items() if k.startswith('Unused'))


@given(feedbacks)
def test_cantools_feedback_frames_decode_with_our_codec(fb):
    can_id = 0x204 + fb.motor_id
    data = DBC.encode_message(can_id, {'Angle': fb.angle, 'Speed': fb.rpm,
                                       'Current': fb.current * AMPS_PER_COUNT,
                                       'Temperature': fb.temperature})
    assert gm6020.decode_feedback(can_id, data) == fb


@settings(max_examples=50)
@given(command_values(16384), st.sampled_from([(Mode.CURRENT, 0x1FE), (Mode.CURRENT, 0x2FE),
                                               (Mode.VOLTAGE, 0x1FF), (Mode.VOLTAGE, 0x2FF)]))
def test_cantools_command_frames_decode_with_our_codec(raw, mode_id):
    mode, can_id = mode_id
    message = DBC.get_message_by_frame_id(can_id)
    scale = AMPS_PER_COUNT if mode is Mode.CURRENT else 1
    values = {s.name: 0 for s in message.signals}
    base = 1 if can_id & 0x100 else 5
    mine = {m: v for m, v in raw.items() if base <= m < base + 4}
    for m, v in mine.items():
        values[f'{mode.value.capitalize()}_{m}'] = v * scale
    got_mode, decoded = gm6020.decode_command(can_id, DBC.encode_message(can_id, values))
    assert got_mode is mode
    assert decoded == {m: mine.get(m, 0) for m in range(base, min(base + 4, 8))}


def test_candump_lines_decode_on_the_command_line():
    """The bring-up command: candump can0 | python -m cantools decode config/gm6020.dbc"""
    fb_id, fb = gm6020.encode_feedback(Feedback(1, 258, -200, 16, 30))
    (cmd_id, cmd), = gm6020.encode_commands(Mode.CURRENT, {1: 1000, 3: -2})
    lines = ''.join(f'  can0  {i:03X}   [8]  {" ".join(f"{b:02X}" for b in d)}\n'
                    for i, d in ((fb_id, fb), (cmd_id, cmd)))
    out = subprocess.run([sys.executable, '-m', 'cantools', 'decode', 'config/gm6020.dbc'],
                         input=lines, capture_output=True, text=True, cwd=ROOT, timeout=60,
                         check=True).stdout
    assert 'GM6020_Feedback_1(' in out and 'Angle: 258 count' in out
    assert 'Speed: -200 rpm' in out and 'Temperature: 30 degC' in out
    assert f'Current_1: {1000 * AMPS_PER_COUNT} A' in out
    assert f'Current_3: {-2 * AMPS_PER_COUNT} A' in out
