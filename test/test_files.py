"""write_atomic: the old file or the new one, never half of one, and no temporary left."""
import os
import stat

import pytest

from logspiral_ros.model.files import write_atomic


def _entries(folder):
    return sorted(p.name for p in folder.iterdir())


def test_writes_beside_the_target_with_its_extension_and_leaves_nothing_else(tmp_path):
    seen = []

    def write(tmp):
        seen.append(tmp)
        tmp.write_text('new')
    path = write_atomic(tmp_path / 'sub' / 'plot.png', write)
    assert path.read_text() == 'new' and _entries(path.parent) == ['plot.png']
    assert seen[0].parent == path.parent and seen[0].suffix == '.png'   # matplotlib's format
    assert seen[0].name != path.name


@pytest.mark.parametrize('error', [OSError('disk full'), KeyboardInterrupt()])
def test_a_writer_that_fails_halfway_leaves_the_old_file_whole(tmp_path, error):
    path = tmp_path / 'g.urdf'
    path.write_text('old')

    def write(tmp):
        tmp.write_text('half')
        raise error
    with pytest.raises(type(error)):
        write_atomic(path, write)
    assert path.read_text() == 'old' and _entries(tmp_path) == ['g.urdf']


def test_the_file_gets_the_usual_permissions(tmp_path):
    """Created by the writer under the umask, as a plain write would be (mkstemp's 0600
    would hide a URDF or an STL from every other user)."""
    old = os.umask(0o022)               # a umask that lets others read (077 would hide both)
    try:
        plain = tmp_path / 'plain.txt'
        plain.write_text('x')
        path = write_atomic(tmp_path / 'atomic.txt', lambda tmp: tmp.write_text('x'))
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(path).st_mode) == stat.S_IMODE(os.stat(plain).st_mode) == 0o644
