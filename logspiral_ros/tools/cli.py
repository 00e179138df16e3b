"""Command-line parsing shared by the executables: a bad flag is one line and exit code 2."""
from __future__ import annotations

import argparse
import sys


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error prints ``prog: error: message`` alone (no usage block)."""

    def error(self, message: str) -> None:
        print(f'{self.prog}: error: {message}', file=sys.stderr)
        sys.exit(2)

    def check_namespace(self, namespace: str) -> None:
        """``--namespace`` as ROS reads it (a leading '/' added), else a usage error."""
        if not namespace.strip('/'):
            return
        from rclpy.validate_namespace import validate_namespace
        try:
            validate_namespace('/' + namespace.strip('/'))
        except Exception as err:  # noqa: BLE001 - rclpy's InvalidNamespaceException
            # its first line; the next two point at the character
            reason = str(err).splitlines()[0].removeprefix('Invalid namespace: ')
            self.error(f'--namespace {namespace!r}: {reason.rstrip(":")}')
