"""``python -m logspiral_ros <executable> [args]``: the same entry points ``ros2 run`` uses."""
import importlib
import sys

from logspiral_ros.executables import EXECUTABLES


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    names = ', '.join(sorted(EXECUTABLES))
    usage = f'usage: python -m logspiral_ros <executable> [args]; executables: {names}'
    if argv[:1] in (['-h'], ['--help']):
        print(usage)
        return 0
    if not argv or argv[0] not in EXECUTABLES:
        print(usage if not argv else f'logspiral_ros: unknown executable {argv[0][:60]!r}; '
              f'allowed: {names}', file=sys.stderr)
        return 2
    module_name, func_name = EXECUTABLES[argv[0]].split(':')
    func = getattr(importlib.import_module(module_name), func_name)
    sys.argv = [argv[0]] + argv[1:]
    result = func()
    return int(result or 0)


if __name__ == '__main__':
    sys.exit(main())
